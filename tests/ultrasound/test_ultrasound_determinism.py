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
