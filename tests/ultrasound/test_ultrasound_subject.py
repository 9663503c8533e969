"""The simulator and CLI on a real virtual subject (rus_gym.anatomy), and the sweep video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from rus_gym.anatomy.tissues import label
from rus_gym.ultrasound import Simulator, coupling_from_gaps, element_gaps, phased_probe
from rus_gym.ultrasound.__main__ import default_pose_mm_deg, main, parse_pose
from rus_gym.ultrasound.metrics import ObservationRegion

subject_mod = pytest.importorskip("rus_gym.anatomy.subject")


@pytest.fixture(scope="module")
def subject():  # type: ignore[no-untyped-def]
    return subject_mod.make_subject(0)


def test_parse_pose_uses_mm_and_degrees() -> None:
    T = parse_pose("10,20,30,180,0,90")
    np.testing.assert_allclose(T[:3, 3], [0.01, 0.02, 0.03])
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)  # rx = 180°: beam down
    with pytest.raises(ValueError, match="pose"):
        parse_pose("1,2,3")


def test_cardiac_window_frame_shows_heart_and_shadows(subject) -> None:  # type: ignore[no-untyped-def]
    probe = phased_probe()
    sim = Simulator(subject.volumes_for("cardiac"), probe, seed=0)
    pose = default_pose_mm_deg(subject, "cardiac")
    T = parse_pose(",".join(str(v) for v in pose))
    T[2, 3] -= 2e-3  # the skin over the heart slopes by ~10°: a level face pressed 2 mm in couples fully
    c = coupling_from_gaps(element_gaps(subject.heightmap, T, probe))
    assert c.sum() > 0.9 * probe.n_lines  # face on the skin
    f = sim.render(T, coupling=c, force=2.5)
    labs = set(np.unique(f.labels).tolist())
    assert label("myocardium") in labs or label("blood") in labs
    fov = sim.fov
    assert f.bmode[fov].mean() > 10
    # Shadowed pixels (behind bone/lung) are darker than visible soft tissue.
    soft = f.visible & fov & (f.bmode > 0)
    if (~f.visible & fov).sum() > 50:
        assert f.bmode[~f.visible & fov].mean() < 0.5 * f.bmode[soft].mean()
    om = ObservationRegion.for_probe(probe, 0.03, 0.12)
    mu, mu0 = om.means(f.bmode)
    assert 0 < mu0 < 1 and mu.shape == (24,)


def test_cli_render_and_sweep(tmp_path: Path) -> None:
    out = tmp_path / "img.png"
    assert (
        main(
            [
                "render",
                "--subject",
                "0",
                "--probe",
                "phased",
                "--size",
                "96",
                "--scale",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (96, 96) and img.max() > 100
    vid = tmp_path / "sweep.avi"
    assert (
        main(
            [
                "sweep",
                "--subject",
                "0",
                "--probe",
                "phased",
                "--size",
                "64",
                "--scale",
                "1",
                "--frames",
                "5",
                "--length-mm",
                "20",
                "--out",
                str(vid),
            ]
        )
        == 0
    )
    cap = cv2.VideoCapture(str(vid))
    n = 0
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        n += 1
    cap.release()
    assert n == 5


def _with_and_without_fascia(subject, window: str, probe, press: float, force: float):  # type: ignore[no-untyped-def]
    """The frames of ``window``'s default pose, pressed ``press`` (m) into the skin, with and without the fascia
    echo."""
    T = parse_pose(",".join(str(v) for v in default_pose_mm_deg(subject, window)))
    T[2, 3] -= press
    c = coupling_from_gaps(element_gaps(subject.heightmap, T, probe))
    return [Simulator(subject.volumes_for(window), probe, seed=0, fascia=f).render(T, coupling=c, force=force)
            for f in (True, False)]


def test_fascia_echo_leaves_the_chest_alone_and_outlines_the_forearm_muscles(subject) -> None:  # type: ignore[no-untyped-def]
    """The fascia echo is only where two skeletal muscles meet: the cardiac frame is bit-identical with and
    without it, a transverse forearm frame is not."""
    from rus_gym.ultrasound import linear_probe

    chest = _with_and_without_fascia(subject, "cardiac", phased_probe(), 2e-3, 2.5)
    np.testing.assert_array_equal(chest[0].bmode, chest[1].bmode)
    lin = linear_probe(out_size=128)
    arm = _with_and_without_fascia(subject, "forearm", lin, 1e-3, 3.0)
    assert np.isin(arm[0].labels, [label(n) for n in ("extensor_digitorum", "extensor_digiti_minimi")]).any()
    assert (arm[0].bmode.astype(int) - arm[1].bmode).max() > 40  # the septa are bright lines (measured: 127 grey)
    with pytest.raises(TypeError, match="fascia"):
        Simulator(subject.volumes_for("forearm"), lin, fascia="yes")  # type: ignore[arg-type]
