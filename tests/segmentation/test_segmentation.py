"""Tests of rus_gym.segmentation: the ARUS U-Net, its data, training, shipped weights and CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rus_gym.anatomy.tissues import label
from rus_gym.errors import CorruptFileError, UnknownNameError
from rus_gym.segmentation import SEGMENTATION_TASKS, UNet, UNetConfig, load_segmenter
from rus_gym.segmentation.data import EXTENSORS, get_task, load_dataset, render_frames
from rus_gym.segmentation.metrics import ConfusionCounter, dice_iou, markdown_table, report
from rus_gym.segmentation.segmenter import Segmenter, read_weights, save_weights, shipped_weights
from rus_gym.segmentation.unet import FAST_CONFIG, PAPER_CONFIG, segmentation_loss

torch.set_num_threads(1)


# ---------------------------------------------------------------------------------------------- network
def test_paper_config_is_depth_4_with_64_filters_and_31m_parameters():
    net = UNet(6, PAPER_CONFIG)
    assert PAPER_CONFIG.depth == 4 and PAPER_CONFIG.base_filters == 64 and PAPER_CONFIG.input_size == 128
    assert len(net.down) == 4 and len(net.up) == 4
    convs = [[m for m in b.modules() if isinstance(m, torch.nn.Conv2d)] for b in net.down]
    assert [c[0].out_channels for c in convs] == [64, 128, 256, 512]
    assert next(m for m in net.bottleneck.modules() if isinstance(m, torch.nn.Conv2d)).out_channels == 1024
    # Ronneberger's U-Net has 31.0 M parameters; ours adds BN and a 6-class head
    assert net.n_parameters() == 31_036_806


def test_fast_variant_is_small():
    net = UNet(6, FAST_CONFIG)
    assert net.n_parameters() < 600_000  # ≤ 2 MB even in float32


@pytest.mark.parametrize("shape", [(1, 1, 64, 64), (3, 1, 32, 48)])
def test_unet_output_shape(shape):
    net = UNet(4, FAST_CONFIG, depth=2).eval()
    with torch.inference_mode():
        out = net(torch.rand(*shape))
    assert out.shape == (shape[0], 4, *shape[2:])


def test_bad_config_raises():
    with pytest.raises(ValueError, match="input_size"):
        UNetConfig(depth=4, input_size=120)
    with pytest.raises(ValueError, match="n_classes"):
        UNet(1, FAST_CONFIG)
    with pytest.raises(UnknownNameError, match="variant"):
        load_segmenter("forearm", "huge")
    with pytest.raises(UnknownNameError, match="task"):
        load_segmenter("knee")


def test_predict_shapes_and_probabilities():
    seg = load_segmenter("forearm", "fast", pretrained=False)
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (128, 128), dtype=np.uint8)
    labels, prob = seg.predict(frame)
    assert labels.shape == (128, 128) and labels.dtype == np.int64
    assert prob.shape == (len(seg.classes), 128, 128) and prob.dtype == np.float32
    np.testing.assert_allclose(prob.sum(axis=0), 1.0, atol=1e-5)
    np.testing.assert_array_equal(labels, prob.argmax(axis=0))
    batch = rng.integers(0, 256, (3, 96, 80), dtype=np.uint8)  # another size: resized inside
    lb, pb = seg.predict(batch)
    assert lb.shape == (3, 96, 80) and pb.shape == (3, len(seg.classes), 96, 80)
    with pytest.raises(ValueError, match="bmode"):
        seg.predict(frame.astype(np.float32))


def test_predict_is_deterministic_and_batch_consistent():
    a = load_segmenter("arus_simple", "fast", pretrained=False)
    b = load_segmenter("arus_simple", "fast", pretrained=False)
    frames = np.random.default_rng(1).integers(0, 256, (2, 128, 128), dtype=np.uint8)
    la, pa = a.predict(frames)
    lb, pb = b.predict(frames)
    np.testing.assert_array_equal(pa, pb)
    l0, p0 = a.predict(frames[0])
    np.testing.assert_allclose(p0, pa[0], atol=1e-5)


# ---------------------------------------------------------------------------------------------- labels
def test_label_map_on_a_synthetic_label_image():
    task = get_task("forearm")
    assert task.classes == ("background", "bone", *EXTENSORS)
    lab = np.zeros((4, 128), np.uint8)
    names = ["air", "skin", "fat", "muscle", "bone", *EXTENSORS, "pla"]
    for k, n in enumerate(names):
        lab[:, k * 10:(k + 1) * 10] = label(n)
    out = task.label_map(lab)
    expect = [0, 0, 0, 0, 1, 2, 3, 4, 5, 1]
    assert [int(out[0, k * 10 + 5]) for k in range(len(names))] == expect
    simple = get_task("arus_simple")
    lab2 = np.array([[label("gelatine"), label("pva"), label("pla"), label("extensor_digitorum")]], np.uint8)
    np.testing.assert_array_equal(simple.label_map(lab2), [[0, 2, 1, 0]])
    realistic = get_task("arus_realistic")
    assert realistic.n_classes == 6 and realistic.label_map(lab2).tolist() == [[0, 0, 1, 4]]


def test_label_map_blanks_uncoupled_columns():
    task = get_task("forearm")
    lab = np.full((128, 128), label("bone"), np.uint8)
    full = task.label_map(lab)
    coupling = np.ones(128)
    coupling[:64] = 0.0  # left half of the array lifted
    half = task.label_map(lab, coupling)
    assert full.all()
    # the 38 mm array spans ±40 of the 0.47 mm pixels about the centre column 64 of the 60 mm wide image:
    # the lifted left half and everything beside the array carry no echo
    assert not half[:, :64].any() and not half[:, 106:].any()
    assert half[:, 66:101].all()
    with pytest.raises(ValueError, match="coupling"):
        task.label_map(lab, np.ones(5))
    with pytest.raises(ValueError, match="labels"):
        task.label_map(lab.astype(np.float32))


# ---------------------------------------------------------------------------------------------- metrics
def test_dice_iou_known_values():
    truth = np.array([[0, 1, 1, 1], [0, 0, 2, 2]])
    pred = np.array([[0, 1, 1, 0], [0, 0, 2, 0]])
    dice, iou = dice_iou(pred, truth, 3)
    assert dice[1] == pytest.approx(2 * 2 / (2 + 3))
    assert iou[1] == pytest.approx(2 / 3)
    assert dice[2] == pytest.approx(2 * 1 / (1 + 2)) and iou[2] == pytest.approx(0.5)
    c = ConfusionCounter(4)
    c.update(pred, truth)
    rep = report(c, ["bg", "a", "b", "never"])
    assert rep["classes"]["never"]["dice"] is None
    assert rep["overall"]["dice"] == pytest.approx((dice[1] + dice[2]) / 2)
    assert "| a (class 1) | 0.80 | 0.67 |" in markdown_table(rep)


# ---------------------------------------------------------------------------------------------- training
def _synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noisy images with a bright disc (class 1) and a dark bar (class 2) at random places."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:32, :32]
    img = rng.normal(110, 25, (n, 32, 32))
    tgt = np.zeros((n, 32, 32), np.int64)
    for i in range(n):
        cy, cx = rng.integers(8, 24, 2)
        disc = (yy - cy) ** 2 + (xx - cx) ** 2 < 25
        r0 = int(rng.integers(2, 26))
        bar = (yy >= r0) & (yy < r0 + 4) & ~disc
        img[i][disc] += 90
        img[i][bar] -= 80
        tgt[i][disc], tgt[i][bar] = 1, 2
    return np.clip(img, 0, 255).astype(np.uint8), tgt


def test_tiny_net_overfits_tiny_synthetic_dataset():
    torch.manual_seed(0)
    cfg = UNetConfig(depth=2, base_filters=8, dropout=0.0, input_size=32)
    net = UNet(3, cfg)
    seg = Segmenter("arus_simple", net)
    imgs, tgts = _synthetic(16, 0)
    x = torch.from_numpy(imgs).float().div(255).unsqueeze(1)
    y = torch.from_numpy(tgts)

    def fg_dice() -> float:
        seg.model.eval()
        pred, _ = seg.predict(imgs)
        d, _ = dice_iou(pred, tgts, 3)
        return float(np.nanmean(d[1:]))

    before = fg_dice()
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        net.train()
        loss = segmentation_loss(net(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    after = fg_dice()
    assert losses[-1] < 0.5 * losses[0]
    assert before < 0.5 and after > 0.85, (before, after)


def test_segmentation_loss_is_lower_for_the_right_answer():
    y = torch.zeros(1, 8, 8, dtype=torch.int64)
    y[0, 2:6, 2:6] = 1
    good = torch.nn.functional.one_hot(y, 2).permute(0, 3, 1, 2).float() * 8 - 4
    assert float(segmentation_loss(good, y)) < 0.1 < float(segmentation_loss(-good, y))


def test_train_checkpoints_and_resumes(tmp_path):
    kw: dict[str, Any] = dict(n_train=1, n_val=1, per_source=4, batch_size=2, max_batches=2,
              config=UNetConfig(depth=2, base_filters=4, input_size=32), log=lambda s: None)
    from rus_gym.segmentation.train import train

    r1 = train("arus_simple", "fast", 1, tmp_path, **kw)
    assert (tmp_path / "last.pt").is_file() and (tmp_path / "best.pt").is_file()
    assert len(r1["history"]) == 1
    r2 = train("arus_simple", "fast", 2, tmp_path, resume=True, **kw)
    assert [h["epoch"] for h in r2["history"]] == [0, 1]
    hist = json.loads((tmp_path / "history.json").read_text())
    assert len(hist["history"]) == 2
    seg = load_segmenter("arus_simple", weights=tmp_path / "best.pt")
    assert seg.model.config.base_filters == 4
    (tmp_path / "last.pt").write_bytes(b"garbage")
    with pytest.raises(CorruptFileError, match=r"last\.pt"):
        train("arus_simple", "fast", 3, tmp_path, resume=True, **kw)


# ---------------------------------------------------------------------------------------------- data
def test_render_frames_is_deterministic_and_labelled():
    a = render_frames("arus_realistic", 7, 3, seed=0)
    b = render_frames("arus_realistic", 7, 3, seed=0)
    c = render_frames("arus_realistic", 7, 3, seed=1)
    np.testing.assert_array_equal(a.bmode, b.bmode)
    np.testing.assert_array_equal(a.target, b.target)
    assert not np.array_equal(a.bmode, c.bmode)
    assert a.bmode.shape == (3, 128, 128) and a.target.max() < 6
    assert set(np.unique(a.target)) >= {0, 1}  # bone in view
    assert (a.target > 1).any()  # some extensor in view


def test_load_dataset_caches(tmp_path, monkeypatch):
    monkeypatch.setenv("RUS_GYM_CACHE", str(tmp_path))
    fs = load_dataset("arus_simple", "val", n_sources=1, per_source=2)
    files = list((tmp_path / "segmentation").glob("*.npz"))
    assert len(files) == 1 and len(fs) == 2
    again = load_dataset("arus_simple", "val", n_sources=1, per_source=2)
    np.testing.assert_array_equal(fs.bmode, again.bmode)
    files[0].write_bytes(b"not a zip")
    with pytest.raises(CorruptFileError, match="delete it"):
        load_dataset("arus_simple", "val", n_sources=1, per_source=2)


# ---------------------------------------------------------------------------------------------- weights
@pytest.fixture(scope="module")
def held_out_forearm():
    """Frames of two test subjects, never seen in training."""
    return load_dataset("forearm", "test", per_source=6, sources=[1100, 1101], cache=False)


def _require(task: str) -> Path:
    p = shipped_weights(task, "fast")
    if not p.is_file():
        pytest.fail(f"shipped weights {p} missing")
    return p


def test_shipped_weights_are_small_and_load():
    for task in SEGMENTATION_TASKS:
        p = shipped_weights(task, "fast")
        if task != "forearm" and not p.is_file():
            continue
        _require(task)
        assert p.stat().st_size <= 2 * 1024 * 1024
        seg = load_segmenter(task)
        assert seg.classes == SEGMENTATION_TASKS[task].classes and seg.variant == "fast"


def test_shipped_forearm_weights_beat_trivial_baselines(held_out_forearm):
    _require("forearm")
    seg = load_segmenter("forearm")
    pred, _ = seg.predict(held_out_forearm.bmode)
    dice, _ = dice_iou(pred, held_out_forearm.target, seg.task.n_classes)
    # the all-background baseline scores 0; the "every in-view pixel is the commonest class" baseline:
    truth = held_out_forearm.target
    common = np.bincount(truth[truth > 0]).argmax()
    trivial, _ = dice_iou(np.where(held_out_forearm.bmode > 0, common, 0), truth, seg.task.n_classes)
    # measured on these 12 frames with the shipped weights: bone 0.94, extensors 0.78–0.94, mean 0.90;
    # the trivial baseline scores ≤ 0.02 on every foreground class
    assert dice[1] > 0.8, dice  # bone
    assert dice[list(seg.classes).index("extensor_digitorum")] > 0.5, dice
    assert np.nanmean(dice[1:]) > 0.75 > np.nanmean(trivial[1:]) + 0.5, (dice, trivial)


@pytest.fixture(scope="module")
def forearm_to_the_wrist():
    """More frames of the two held-out subjects: enough to reach the trajectory's extensor-free wrist."""
    return load_dataset("forearm", "test", per_source=12, sources=[1100, 1101], cache=False)


def test_forearm_frames_reach_the_wrist_where_no_extensor_lies(forearm_to_the_wrist):
    """The forearm draws cover RusMuscle-v0's whole trajectory, whose distal part has no extensor bellies."""
    fs = forearm_to_the_wrist
    has_bone = (fs.target == 1).any(axis=(1, 2))
    no_extensor = ~(fs.target > 1).any(axis=(1, 2))
    assert (has_bone & no_extensor).sum() >= 3, (has_bone & no_extensor).sum()
    assert (fs.target > 1).any(axis=(1, 2)).sum() >= 12


def test_shipped_forearm_weights_do_not_paint_extensors_at_the_wrist(forearm_to_the_wrist):
    """On held-out frames without an extensor the net segments almost none. Measured on test subjects 1100–1103
    (12 frames each, 8 of them without an extensor): no extensor pixel with the shipped weights; 2.9 % of the
    frame (7 of 8 frames above 0.5 %) with those trained on data version 1, which stopped at +0.28 L, and 1.3 %
    with version 2's (to the wrist, but the muscles not yet outlined by their fascia)."""
    _require("forearm")
    seg = load_segmenter("forearm")
    fs = forearm_to_the_wrist
    neg = ~(fs.target > 1).any(axis=(1, 2))
    pred, _ = seg.predict(fs.bmode[neg])
    share = (pred > 1).mean(axis=(1, 2))
    assert share.mean() < 0.01, share


@pytest.mark.slow
def test_shipped_realistic_phantom_weights_segment_held_out_speckle():
    """Table II's five classes on a speckle realisation and poses never trained on (measured: 0.85–0.95)."""
    _require("arus_realistic")
    seg = load_segmenter("arus_realistic")
    frames = load_dataset("arus_realistic", "test", per_source=8, sources=[20000], cache=False)
    pred, _ = seg.predict(frames.bmode)
    dice, _ = dice_iou(pred, frames.target, seg.task.n_classes)
    assert np.all(dice[1:] > 0.75), dice


def test_corrupt_weights_raise(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(CorruptFileError, match=r"bad\.pt"):
        load_segmenter("forearm", weights=bad)
    net = UNet(6, UNetConfig(depth=2, base_filters=4, input_size=32))
    good = save_weights(tmp_path / "ok.pt", net, "forearm", "custom")
    data = good.read_bytes()
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError, match=r"trunc\.pt"):
        load_segmenter("forearm", weights=trunc)
    other = tmp_path / "other.pt"
    torch.save({"hello": 1}, other)
    with pytest.raises(CorruptFileError, match="not a rus_gym segmentation file"):
        read_weights(other)
    d = torch.load(good, weights_only=True)
    d["config"]["base_filters"] = 8  # tensors no longer fit
    mism = tmp_path / "mismatch.pt"
    torch.save(d, mism)
    with pytest.raises(CorruptFileError, match="do not fit"):
        load_segmenter("forearm", weights=mism)
    with pytest.raises(ValueError, match="task"):
        load_segmenter("arus_simple", weights=good)
    with pytest.raises(FileNotFoundError, match="weights"):
        load_segmenter("forearm", weights=tmp_path / "none.pt")


def test_half_precision_weights_predict_like_the_float_net(tmp_path):
    torch.manual_seed(3)
    net = UNet(6, FAST_CONFIG).eval()
    p = save_weights(tmp_path / "w.pt", net, "forearm", "fast")
    seg = load_segmenter("forearm", weights=p)
    frames = np.random.default_rng(2).integers(0, 256, (2, 128, 128), dtype=np.uint8)
    _, p1 = seg.predict(frames)
    _, p0 = Segmenter("forearm", net).predict(frames)
    assert np.abs(p1 - p0).max() < 0.02


# ---------------------------------------------------------------------------------------------- CLI
def test_cli_evaluate_prints_tables(tmp_path, capsys):
    from rus_gym.segmentation.__main__ import main

    net = UNet(3, UNetConfig(depth=2, base_filters=4, input_size=32))
    w = save_weights(tmp_path / "w.pt", net, "arus_simple", "custom")
    out = tmp_path / "rep.json"
    assert main(["evaluate", "--task", "arus_simple", "--weights", str(w), "--subjects", "20000",
                 "--per-source", "2", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| bone (class 1) |" in text and "| muscle (class 2) |" in text and "| Overall |" in text
    rep = json.loads(out.read_text())
    assert rep["n_frames"] == 2 and set(rep["classes"]) == {"background", "bone", "muscle"}


@pytest.mark.slow
def test_paper_configuration_trains_a_few_iterations(tmp_path):
    from rus_gym.segmentation.train import train

    res = train("arus_simple", "paper", 1, tmp_path, n_train=1, n_val=1, per_source=4, batch_size=2,
                max_batches=2, log=lambda s: None)
    assert np.isfinite(res["history"][0]["loss"])
    seg = load_segmenter("arus_simple", "paper", weights=tmp_path / "best.pt")
    assert seg.model.n_parameters() == 31_036_806 - 3 * 64 - 3  # a 3-class head
    shutil.rmtree(tmp_path)
