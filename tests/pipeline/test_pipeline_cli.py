import csv
import json

import cv2
import numpy as np
import open3d as o3d
import pytest

from rus_gym.pipeline.cli import main
from rus_gym.pipeline.synthetic import synthetic_views


def _write_ply(path, pts):
    o3d.io.write_point_cloud(str(path), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    views, kp, _ = synthetic_views(np.random.default_rng(11), n_views=2, points_per_view=120_000)
    _write_ply(d / "body.ply", views[0])
    np.save(d / "more.npy", views[1])
    kp_mm = {k: (kp[i] * 1e3).tolist() for i, k in enumerate("ABCD")}
    (d / "kp.json").write_text(json.dumps({"units": "mm", **kp_mm}))
    return d, kp


def test_plan_cardiac_cli(data, capsys):
    d, kp = data
    out = d / "plan.json"
    rc = main(["plan-cardiac", "--cloud", str(d / "body.ply"), "--views", str(d / "more.npy"),
               "--keypoints", str(d / "kp.json"), "--n-paths", "3", "--out", str(out)])
    assert rc == 0
    plan = json.loads(out.read_text())
    assert plan["units"] == {"length": "m", "angle": "deg"}
    assert len(plan["paths"]) == 3
    np.testing.assert_allclose(plan["keypoints"]["A"], kp[0], atol=1e-9)
    pose = np.array(plan["paths"][0]["poses_tang"][0])
    assert -0.3 < pose[1] < 0.0 and 0.1 < pose[2] < 0.3  # on the chest, metres
    T = np.array(plan["paths"][0]["T_ref_probe"][0])
    assert T[2, 2] < -0.9  # beam points down into the supine body


def test_plan_cardiac_cli_view_priors(data, tmp_path, capsys):
    d, _ = data
    (tmp_path / "pri.json").write_text(json.dumps([np.eye(4).tolist()]))
    args = ["plan-cardiac", "--cloud", str(d / "body.ply"), "--views", str(d / "more.npy"),
            "--keypoints", str(d / "kp.json"), "--n-paths", "2", "--out", str(tmp_path / "p.json")]
    assert main([*args, "--view-priors", str(tmp_path / "pri.json")]) == 0
    assert len(json.loads((tmp_path / "p.json").read_text())["view_transforms"]) == 2
    (tmp_path / "bad.json").write_text(json.dumps([np.eye(4).tolist(), np.eye(4).tolist()]))
    assert main([*args, "--view-priors", str(tmp_path / "bad.json")]) == 2
    assert "one per --views entry" in capsys.readouterr().err


def test_plan_cardiac_cli_errors(data, tmp_path, capsys):
    d, kp = data
    (tmp_path / "empty.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n"
        "end_header\n"
    )
    rc = main(["plan-cardiac", "--cloud", str(tmp_path / "empty.ply"), "--keypoints", str(d / "kp.json"),
               "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "no points" in capsys.readouterr().err
    nan = np.zeros((100, 3))
    nan[3, 1] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    rc = main(["plan-cardiac", "--cloud", str(tmp_path / "nan.npy"), "--keypoints", str(d / "kp.json"),
               "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "NaN" in capsys.readouterr().err
    far = {k: [5000.0, 0.0, float(i)] for i, k in enumerate("ABCD")}
    (tmp_path / "far.json").write_text(json.dumps({"units": "mm", **far}))
    rc = main(["plan-cardiac", "--cloud", str(d / "body.ply"), "--keypoints", str(tmp_path / "far.json"),
               "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "not on the body cloud" in capsys.readouterr().err
    (tmp_path / "bad.json").write_text(json.dumps({"A": [0, 0, 0]}))
    rc = main(["plan-cardiac", "--cloud", str(d / "body.ply"), "--keypoints", str(tmp_path / "bad.json"),
               "--out", str(tmp_path / "x.json")])
    assert rc == 2 and "lacks keypoint B" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def _write_video(path, n=12, shape=(96, 128)):
    rows, cols = shape
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (cols, rows), False)
    assert vw.isOpened()
    rr, cc = np.mgrid[0:rows, 0:cols]
    th = np.arctan2(cc - (cols - 1) / 2, rr)
    for i in range(n):
        centre = np.deg2rad(-20 + 40 * i / (n - 1))  # the bright region sweeps left → right
        img = np.where(np.abs(th - centre) < np.deg2rad(22), 180, 10).astype(np.uint8)
        vw.write(img)
    vw.release()


def test_isc_cli(tmp_path):
    _write_video(tmp_path / "echo.avi")
    out = tmp_path / "angles.csv"
    assert main(["isc", "--video", str(tmp_path / "echo.avi"), "--out", str(out)]) == 0
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 12
    phi = np.array([float(r["phi_deg"]) for r in rows])
    assert phi[0] < -10 and phi[-1] > 10 and np.all(np.diff(phi) >= -1e-9)
    assert all(r["active"] == "1" for r in rows)
    assert float(rows[0]["time_s"]) == 0.0 and float(rows[1]["time_s"]) == pytest.approx(0.04)


def test_isc_cli_unreadable(tmp_path, capsys):
    (tmp_path / "junk.mp4").write_bytes(b"not a video at all" * 10)
    rc = main(["isc", "--video", str(tmp_path / "junk.mp4"), "--out", str(tmp_path / "a.csv")])
    assert rc == 2 and "video file" in capsys.readouterr().err
    rc = main(["isc", "--video", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "a.csv")])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
