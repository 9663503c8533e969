"""Shared subjects for the anatomy tests (built once per session into the run's private cache)."""

from __future__ import annotations

import pytest

from rus_gym.anatomy import Subject, make_subject

SANITY_IDS = (3, 1004, 1150)  # one subject from each split


@pytest.fixture(scope="session")
def subjects() -> dict[int, Subject]:
    return {i: make_subject(i) for i in SANITY_IDS}
