"""``eval.compare --subjects`` takes ranges and the bench phantoms' names beside ids and splits."""

from __future__ import annotations

import pytest

from eval.compare import resolve_subjects
from rus_gym.anatomy import PHANTOM_IDS
from rus_gym.errors import UnknownNameError


def test_phantom_names_ranges_and_negative_ids_mix() -> None:
    assert resolve_subjects("cirs_thyroid_074,-2,1100-1102") == [
        PHANTOM_IDS["cirs_thyroid_074"], -2, 1100, 1101, 1102]


def test_a_split_and_its_limit_still_resolve() -> None:
    assert resolve_subjects("test", 2) == [1100, 1101]


def test_an_unknown_name_lists_the_phantoms() -> None:
    with pytest.raises(UnknownNameError, match="cirs_breast_073"):
        resolve_subjects("cirs_thyroidx")
