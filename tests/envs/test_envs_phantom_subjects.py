"""Bench phantoms as subjects: ``subjects=`` takes their names, ``make_subject`` their ids."""

from __future__ import annotations

import pytest

from rus_gym.anatomy import PHANTOM_IDS, PHANTOMS, make_subject, phantom
from rus_gym.envs.base import resolve_subjects
from rus_gym.errors import UnknownNameError


def test_every_phantom_name_resolves_to_its_own_id() -> None:
    ids = [resolve_subjects(name) for name in PHANTOMS]
    assert ids == [[PHANTOM_IDS[name]] for name in PHANTOMS]
    assert len({i[0] for i in ids}) == len(PHANTOMS)


def test_names_mix_with_ids_in_a_list_and_keep_their_order() -> None:
    assert resolve_subjects([1100, "cirs_breast_073", PHANTOM_IDS["cirs_lumbar_034"]]) == [
        1100, PHANTOM_IDS["cirs_breast_073"], PHANTOM_IDS["cirs_lumbar_034"]]


def test_make_subject_of_a_phantom_id_is_the_phantom() -> None:
    assert make_subject(PHANTOM_IDS["arus_forearm_simple"]) is phantom("arus_forearm_simple")


def test_a_misspelt_phantom_name_names_the_close_match() -> None:
    with pytest.raises(UnknownNameError, match="cirs_thyroid_074"):
        resolve_subjects("cirs_thyroid")


def test_an_unknown_negative_id_lists_the_phantom_ids() -> None:
    with pytest.raises(ValueError, match="cirs_thyroid_074=-1"):
        resolve_subjects([-99])


def test_each_phantom_has_its_own_cache_key_apart_from_the_virtual_subjects() -> None:
    from rus_gym.anatomy.imported import subject_key

    keys = {subject_key(pid) for pid in PHANTOM_IDS.values()} | {subject_key(1100)}
    assert len(keys) == len(PHANTOM_IDS) + 1


def test_an_id_spec_string_resolves_like_the_cli_ranges() -> None:
    """``subjects="0-3"`` (what ``--env-kwargs subjects:0-3`` passes) is the ids 0-3; unknown ids still raise."""
    assert resolve_subjects("0-3") == [0, 1, 2, 3]
    assert resolve_subjects("1100,1102-1103") == [1100, 1102, 1103]
    with pytest.raises(ValueError, match="1300 is not a known subject"):
        resolve_subjects("1298-1300")
