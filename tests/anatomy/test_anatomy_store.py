"""The subject store (issue #18): volumes memory-mapped read-only from a mapped copy written once from the
verified cache entry, digest checks at write and first read, stale and damaged copies rewritten, the disk
budget of the copies, the ``cache`` and ``build --backend`` command lines."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import warnings

import numpy as np
import pytest

from rus_gym.anatomy import cache
from rus_gym.anatomy.__main__ import main
from rus_gym.anatomy.volume import LabelVolume
from rus_gym.errors import CorruptFileError

HAVE_RAY = importlib.util.find_spec("ray") is not None


def _volume(seed: int, shape=(40, 30, 20)) -> LabelVolume:
    rng = np.random.default_rng(seed)
    return LabelVolume(labels=rng.integers(0, 9, shape, dtype=np.uint8), spacing=np.array([1e-3, 1e-3, 2e-3]),
                       origin=np.array([-0.1, 0.0, 0.02]), name=f"v{seed}")


@pytest.fixture
def store(tmp_path, monkeypatch):
    """An empty cache root; this process has verified nothing yet."""
    monkeypatch.setenv("RUS_GYM_CACHE", str(tmp_path))
    monkeypatch.delenv("RUS_GYM_MMAP", raising=False)
    monkeypatch.setattr(cache, "_VERIFIED", set())
    return tmp_path


def _entry(root, key: str, seed: int):
    path = root / "anatomy" / key / "cardiac.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    vol = _volume(seed)
    cache.save_volume(path, vol)
    return path, vol


def test_first_load_writes_a_mapped_copy_later_loads_map_it(store):
    path, vol = _entry(store, "a", 0)
    first = cache.load_volume(path)
    raw = path.with_name("cardiac.labels.npy")
    assert raw.exists() and path.with_name("cardiac.map.json").exists()
    second = cache.load_volume(path)
    for v in (first, second):
        assert isinstance(v.labels, np.memmap) and not v.labels.flags.writeable
        assert np.array_equal(v.labels, vol.labels) and v.name == vol.name
        assert np.array_equal(v.spacing, vol.spacing) and np.array_equal(v.origin, vol.origin)
    with pytest.raises(ValueError, match="read-only"):
        second.labels[0, 0, 0] = 1
    # the private path (RUS_GYM_MMAP=0) is the one the entry always had
    private = cache.load_volume(path, mmap=False)
    assert not isinstance(private.labels, np.memmap) and private.labels.flags.writeable
    assert np.array_equal(private.labels, vol.labels)


def test_a_damaged_copy_is_caught_on_first_read_and_rewritten(store, monkeypatch):
    path, vol = _entry(store, "a", 1)
    cache.load_volume(path)
    raw = path.with_name("cardiac.labels.npy")
    data = bytearray(raw.read_bytes())
    data[-5] ^= 0xFF  # one flipped label, same size: only the digest can tell
    raw.write_bytes(bytes(data))
    monkeypatch.setattr(cache, "_VERIFIED", set())  # a new process: the first read checks the digest
    with pytest.warns(RuntimeWarning, match="fails its digest check"):
        again = cache.load_volume(path)
    assert np.array_equal(again.labels, vol.labels)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monkeypatch.setattr(cache, "_VERIFIED", set())
        assert np.array_equal(cache.load_volume(path).labels, vol.labels)  # the rewritten copy passes


def test_the_machines_first_read_is_trusted_by_later_processes(store, monkeypatch):
    path, vol = _entry(store, "a", 6)
    cache.load_volume(path)  # writes the copy (digest of the verified arrays) and records the verified version
    monkeypatch.setattr(cache, "_VERIFIED", set())  # another process

    def no_hash(a):
        raise AssertionError("a verified version is not hashed again")

    monkeypatch.setattr(cache, "_sha256", no_hash)
    assert np.array_equal(cache.load_volume(path).labels, vol.labels)
    raw = path.with_name("cardiac.labels.npy")
    os.utime(raw, ns=(1, 1))  # the copy changed since (another version): verified again
    monkeypatch.setattr(cache, "_VERIFIED", set())
    with pytest.raises(AssertionError, match="not hashed again"):
        cache.load_volume(path)


def test_a_rebuilt_entry_replaces_its_stale_copy(store):
    path, _ = _entry(store, "a", 2)
    cache.load_volume(path)
    _, new = _entry(store, "a", 3)  # the entry is rebuilt (e.g. after corruption) with other labels
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not a fault: no warning
        v = cache.load_volume(path)
    assert np.array_equal(v.labels, new.labels)


def test_a_damaged_entry_still_raises(store):
    path, _ = _entry(store, "a", 4)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CorruptFileError):
        cache.load_volume(path)
    assert not path.with_name("cardiac.labels.npy").exists()


def test_copies_stay_within_the_budget_least_recently_used_first(store, monkeypatch):
    paths = [_entry(store, k, i)[0] for i, k in enumerate("abc")]
    size = 40 * 30 * 20 + 128  # labels + the .npy header
    monkeypatch.setenv("RUS_GYM_MAPPED_GB", str(2.5 * size / 1e9))  # room for two copies
    for i, p in enumerate(paths):
        cache.load_volume(p)
        os.utime(p.with_name("cardiac.map.json"), (1000.0 + i, 1000.0 + i))  # a (pretend) order of use
    kept = sorted(raw.parent.name for raw, _, _ in cache.mapped_files())
    assert kept == ["b", "c"]  # "a", least recently used, went when "c" was written
    assert np.array_equal(cache.load_volume(paths[0]).labels, _volume(0).labels)  # and comes back on demand
    sizes = [n for _, n, _ in cache.mapped_files()]
    assert sizes == [size, size] and cache.prune_mapped(0) == (2, 2 * size) and cache.mapped_files() == []
    monkeypatch.setenv("RUS_GYM_MAPPED_GB", "lots")
    with pytest.raises(ValueError, match="RUS_GYM_MAPPED_GB='lots'"):
        cache.mapped_budget_bytes()


def test_cache_cli_reports_and_prunes_mapped_copies(store, capsys):
    path, _ = _entry(store, "a", 5)
    cache.load_volume(path)
    assert main(["cache", "info"]) == 0
    assert "memory-mapped copies (in anatomy) 1 files" in capsys.readouterr().out
    assert main(["cache", "prune", "--kind", "mapped", "--dry-run"]) == 0
    assert "would remove 1 memory-mapped copies" in capsys.readouterr().out and cache.mapped_files()
    assert main(["cache", "prune", "--kind", "mapped"]) == 0
    assert cache.mapped_files() == [] and path.exists()  # the entry stays


def test_a_subjects_volumes_are_mapped(store):
    from rus_gym.anatomy import make_subject
    from rus_gym.anatomy.subject import clear_memory_cache

    built = make_subject(1100).coarse  # built: private, written to the cache
    clear_memory_cache()
    loaded = make_subject(1100).coarse
    assert isinstance(loaded.labels, np.memmap) and np.array_equal(loaded.labels, built.labels)
    clear_memory_cache()


def test_build_backend_ray_without_ray_names_the_extra(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)
    status = main(["build", "--subjects", "1100", "--backend", "ray", "--out", str(tmp_path / "b.json"),
                   "--no-progress"])
    assert status == 2 and "pip install -e .[distributed]" in capsys.readouterr().err


@pytest.mark.ray
@pytest.mark.skipif(not HAVE_RAY, reason="ray is not installed: pip install -e .[distributed]")
def test_build_backend_ray_fills_the_store(tmp_path):
    import ray

    if not ray.is_initialized():
        from eval.ray_backend import init

        init(num_cpus=2)
    out = tmp_path / "build.json"
    assert main(["build", "--subjects", "1101", "--env", "RusSweep3D-v0", "--backend", "ray", "--workers", "1",
                 "--out", str(out), "--no-progress"]) == 0
    doc = json.loads(out.read_text())
    row = doc["subjects"][0]
    assert doc["backend"] == "ray" and doc["n_failed"] == 0 and row["subject"] == 1101 and row["plan_s"] > 0
    assert any((cache.cache_dir() / "anatomy").glob("*/coarse.npz"))  # the workers' cache is this session's
