"""A pickled simulator renders exactly what the original renders (env pickling and subprocess workers)."""

from __future__ import annotations

import pickle

import numpy as np

from rus_gym.ultrasound import Simulator, linear_probe
from rus_gym.ultrasound import phantoms as ph


def test_pickle_round_trip_renders_identical_frames_and_labels() -> None:
    v = ph.bone_plate()
    sim = Simulator(v, linear_probe(), seed=2)
    sim.render(ph.looking_down())
    clone = pickle.loads(pickle.dumps(sim))
    pose = ph.looking_down(x=0.004)
    a, b = sim.render(pose), clone.render(pose)
    np.testing.assert_array_equal(a.bmode, b.bmode)
    np.testing.assert_array_equal(a.labels, b.labels)  # labels come from a view the kernel writes into
    np.testing.assert_array_equal(a.visible, b.visible)
    assert a.labels.any()


def test_compiled_scan_conversion_matches_cv2_remap_exactly() -> None:
    """The one-pass scan conversion reproduces ``cv2.remap`` (bilinear B-mode, nearest labels) bit for bit,
    for every 1/32-pixel fraction and at the image borders."""
    import cv2

    from rus_gym.ultrasound import _kernels
    from rus_gym.ultrasound.simulator import scan_conversion_tables

    g = np.random.default_rng(0)
    src = (128, 256)
    for trial in range(6):
        mx = g.uniform(-2.0, src[1] + 2.0, (96, 80)).astype(np.float32)
        my = g.uniform(-2.0, src[0] + 2.0, (96, 80)).astype(np.float32)
        if trial == 0:  # a real probe's maps (with the −1 marks outside the field of view)
            from rus_gym.ultrasound import phased_probe

            mx, my = phased_probe(out_size=128).scan_conversion_maps()
        m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        beam = g.integers(0, 256, src, dtype=np.uint8)
        lv = g.integers(0, 256, (*src, 2), dtype=np.uint8)
        out = np.empty(mx.shape, np.uint8)
        out_lv = np.empty((*mx.shape, 2), np.uint8)
        _kernels.scan_convert(beam.reshape(-1), lv.reshape(-1).view(np.uint16), *scan_conversion_tables(m1, m2, src),
                              out.reshape(-1), out_lv.reshape(-1).view(np.uint16))
        ref = cv2.remap(beam, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        ref_lv = cv2.remap(lv, m1, m2, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        np.testing.assert_array_equal(out, ref)
        np.testing.assert_array_equal(out_lv, ref_lv)
    sim = Simulator(ph.bone_plate(), linear_probe(), seed=2)
    assert sim._sc_tables is not None  # the fast path passed its self-check against this OpenCV
