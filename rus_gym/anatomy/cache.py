"""Disk cache of built subjects: one directory per key, one ``.npz`` per volume, each with a digest.

The cache directory is ``$RUS_GYM_CACHE`` if set, else ``~/.cache/rus_gym``; subjects live under
``<cache>/anatomy/<key>/``. A key is the SHA-256 of the parameters, the kind of model,
:data:`CODE_VERSION` and a hash of the geometry sources, so stale entries are never read.
Every file stores a SHA-256 digest of its arrays; a file that cannot be read or whose digest does not
match raises :class:`~rus_gym.errors.CorruptFileError`, and the caller rebuilds and rewrites it.
Label arrays are stored zlib-compressed (level 1: label maps are long runs, so this is fast and small).
Writes go to a temporary file first and are renamed into place, so a crash never leaves half a file.

Memory-mapped store (issue #18). A volume's ``.npz`` is the entry; the first time a volume is loaded on a machine,
:func:`load_volume` also writes its labels uncompressed beside it (``<name>.labels.npy``, with ``<name>.map.json``:
grid, name, the SHA-256 of the labels and the digest of the ``.npz`` it came from) and from then on maps that file
read-only (``np.load(mmap_mode="r")``). Every process of the machine then shares one copy of a subject's volumes in
the page cache instead of holding a private decompressed copy each, and a load costs a header read instead of a
decompression. Checks: the labels' SHA-256 is computed when the mapped copy is written and verified at the first
read of each file version (inode, size, mtime) on the machine: the ``.map.json`` records the version it verified,
and a copy that was rewritten, replaced or touched since is verified again before it is used (once per process); a
mismatch, or a ``.npz`` whose digest no longer matches the ``.map.json`` (it was rebuilt), drops the mapped copy
and writes it again from the verified ``.npz``. Mapped copies are derived data: uncompressed, a subject's cardiac
volumes take about 80 MB, so the copies are kept within ``$RUS_GYM_MAPPED_GB`` (default 16 GB; least recently used
first out — a process that maps a removed file keeps its mapping). Set ``RUS_GYM_MMAP=0`` to load private copies as
before.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import threading
import time
import warnings
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.volume import LabelVolume
from rus_gym.errors import CorruptFileError
from rus_gym.files import write_atomic

__all__ = [
    "CODE_VERSION",
    "cache_dir",
    "cache_key",
    "load_arrays",
    "load_volume",
    "mapped_budget_bytes",
    "mapped_files",
    "mmap_enabled",
    "prune_mapped",
    "save_arrays",
    "save_volume",
    "source_hash",
]

CODE_VERSION: Final = "anatomy-8"
"""Part of every cache key, together with a hash of the geometry sources (:func:`source_hash`)."""

_GEOMETRY_SOURCES: Final = (
    "params.py",
    "model.py",
    "shapes.py",
    "raster.py",
    "phantoms.py",
    "subject.py",
    "tissues.csv",
)


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """SHA-256 of the modules that decide what a cached volume holds, so that an edited geometry never
    reads a stale entry even if :data:`CODE_VERSION` was not bumped."""
    h = hashlib.sha256()
    here = Path(__file__).parent
    for name in _GEOMETRY_SOURCES:
        f = here / name
        h.update(name.encode())
        h.update(f.read_bytes() if f.exists() else b"")
    return h.hexdigest()[:16]


def cache_dir(override: str | os.PathLike[str] | None = None) -> Path:
    """The cache root: ``override`` if given, else ``$RUS_GYM_CACHE``, else ``~/.cache/rus_gym``."""
    if override is not None:
        return Path(override)
    env = os.environ.get("RUS_GYM_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "rus_gym"


def cache_key(kind: str, payload: Mapping[str, Any]) -> str:
    """Hex key of a model kind and its parameters (JSON with sorted keys) and the code version."""
    text = json.dumps(
        {"kind": kind, "code": CODE_VERSION, "src": source_hash(), "params": payload},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def _digest(arrays: dict[str, NDArray[Any]]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _write_npz(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """An uncompressed ``.npz`` (what ``np.savez`` writes) whose bytes depend on the arrays only: entries in
    sorted order with a fixed timestamp, so the same arrays give the same file (``np.savez`` stamps the
    current time into every zip entry)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arrays[name]), allow_pickle=False)


def save_arrays(path: Path, arrays: dict[str, NDArray[Any]]) -> None:
    """Write ``arrays`` with their digest to ``path`` atomically; the same arrays give the same bytes."""
    payload = dict(arrays)
    payload["__digest__"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
    write_atomic(path, lambda tmp: _write_npz(tmp, payload))


def load_arrays(path: Path) -> dict[str, NDArray[Any]]:
    """Read and verify a file written by :func:`save_arrays`; CorruptFileError if it is damaged."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # truncated zip, bad header, …
        raise CorruptFileError(f"cache file {path} cannot be read ({exc.__class__.__name__}: {exc})") from exc
    stored = arrays.pop("__digest__", None)
    if stored is None or bytes(stored.tobytes()).decode(errors="replace") != _digest(arrays):
        raise CorruptFileError(f"cache file {path} fails its digest check")
    return arrays


def save_volume(path: Path, vol: LabelVolume) -> None:
    """Write a label volume (labels zlib-compressed) with its digest."""
    raw = np.ascontiguousarray(vol.labels)
    save_arrays(
        path,
        {
            "labels_z": np.frombuffer(zlib.compress(raw.tobytes(), 1), dtype=np.uint8),
            "shape": np.array(raw.shape, dtype=np.int64),
            "spacing": vol.spacing,
            "origin": vol.origin,
            "name": np.frombuffer(vol.name.encode(), dtype=np.uint8),
        },
    )


def _load_volume_npz(path: Path) -> LabelVolume:
    """Read a volume written by :func:`save_volume` into a private array; CorruptFileError if it is damaged."""
    a = load_arrays(path)
    try:
        shape = tuple(int(s) for s in a["shape"])
        labels = np.frombuffer(zlib.decompress(a["labels_z"].tobytes()), dtype=np.uint8).reshape(shape).copy()
        return LabelVolume(
            labels=labels, spacing=a["spacing"], origin=a["origin"], name=a["name"].tobytes().decode()
        )
    except Exception as exc:
        raise CorruptFileError(f"cache file {path} holds no valid label volume ({exc})") from exc


MAPPED_SUFFIX: Final = ".labels.npy"
"""Suffix of a volume's memory-mapped labels beside its ``.npz`` (``cardiac.npz`` → ``cardiac.labels.npy``)."""
_META_SUFFIX: Final = ".map.json"
_DEFAULT_MAPPED_GB: Final = 16.0
_VERIFIED: set[tuple[str, int, int, int]] = set()  # (path, inode, size, mtime_ns) checked in this process
_VERIFIED_LOCK = threading.Lock()


def mmap_enabled() -> bool:
    """Whether :func:`load_volume` maps volumes (``$RUS_GYM_MMAP`` not ``0``/``false``/``no``)."""
    return os.environ.get("RUS_GYM_MMAP", "1").strip().lower() not in ("0", "false", "no", "off")


def mapped_budget_bytes() -> int:
    """Disk budget of the mapped copies (``$RUS_GYM_MAPPED_GB``, default 16 GB)."""
    text = os.environ.get("RUS_GYM_MAPPED_GB", str(_DEFAULT_MAPPED_GB))
    try:
        gb = float(text)
    except ValueError:
        raise ValueError(f"RUS_GYM_MAPPED_GB={text!r} is invalid; allowed: a number of gigabytes >= 0") from None
    if not gb >= 0:
        raise ValueError(f"RUS_GYM_MAPPED_GB={text!r} is invalid; allowed: a number of gigabytes >= 0")
    return int(gb * 1e9)


def _mapped_paths(path: Path) -> tuple[Path, Path]:
    stem = path.name.removesuffix(".npz")
    return path.with_name(stem + MAPPED_SUFFIX), path.with_name(stem + _META_SUFFIX)


def _stored_digest(path: Path) -> str:
    """The ``__digest__`` member of a :func:`save_arrays` file, read without the other members."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return bytes(z["__digest__"].tobytes()).decode()
    except Exception as exc:
        raise CorruptFileError(f"cache file {path} cannot be read ({exc.__class__.__name__}: {exc})") from exc


def _sha256(a: NDArray[Any]) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).reshape(-1).view(np.uint8).data).hexdigest()


def _write_mapped(raw: Path, meta: Path, vol: LabelVolume, source_digest: str) -> None:
    labels = np.ascontiguousarray(vol.labels)
    write_atomic(raw, lambda tmp: np.save(tmp, labels, allow_pickle=False))
    doc = {
        "shape": list(labels.shape),
        "spacing": [float(x) for x in vol.spacing],
        "origin": [float(x) for x in vol.origin],
        "name": vol.name,
        "sha256": _sha256(labels),
        "source_digest": source_digest,
    }
    doc["verified"] = list(_file_version(raw)[1:])  # the digest is of the verified arrays just written
    write_atomic(meta, json.dumps(doc))
    _verified_mark(raw)
    prune_mapped(mapped_budget_bytes(), keep=raw)


def _file_version(p: Path) -> tuple[str, int, int, int]:
    st = p.stat()
    return (str(p), st.st_ino, st.st_size, st.st_mtime_ns)


def _verified_mark(p: Path) -> None:
    with _VERIFIED_LOCK:
        _VERIFIED.add(_file_version(p))


class _StaleCopy(Exception):
    """The mapped copy was written from an older version of its ``.npz`` entry."""


def _map(raw: Path, meta: Path, source_digest: str) -> LabelVolume | None:
    """The mapped volume if its copy is present, current and intact (digest checked once per file version and
    process); ``None`` (copy removed) otherwise."""
    try:
        doc = json.loads(meta.read_text())
        if doc.get("source_digest") != source_digest:
            raise _StaleCopy(raw)
        labels = np.load(raw, mmap_mode="r", allow_pickle=False)
        if labels.dtype != np.uint8 or list(labels.shape) != doc["shape"]:
            raise CorruptFileError(f"mapped copy {raw} has shape {labels.shape} {labels.dtype}, not {doc['shape']}")
        version = _file_version(raw)
        with _VERIFIED_LOCK:
            checked = version in _VERIFIED or doc.get("verified") == list(version[1:])
        if not checked:
            if _sha256(labels) != doc["sha256"]:
                raise CorruptFileError(f"mapped copy {raw} fails its digest check")
            with _VERIFIED_LOCK:
                _VERIFIED.add(version)
            with contextlib.suppress(OSError):  # the machine's first read of this version: later ones trust it
                write_atomic(meta, json.dumps({**doc, "verified": list(version[1:])}))
        os.utime(meta)  # last use, for the least-recently-used pruning
        return LabelVolume(labels=labels, spacing=np.array(doc["spacing"]), origin=np.array(doc["origin"]),
                           name=str(doc["name"]))
    except FileNotFoundError:
        return None
    except (_StaleCopy, CorruptFileError, ValueError, KeyError, TypeError, OSError) as exc:
        if not isinstance(exc, _StaleCopy):  # a rebuilt entry makes its copy stale: not a fault
            warnings.warn(f"{exc}; writing it again from the cache entry", RuntimeWarning, stacklevel=4)
        raw.unlink(missing_ok=True)
        meta.unlink(missing_ok=True)
        return None


def load_volume(path: Path, *, mmap: bool | None = None) -> LabelVolume:
    """Read a volume written by :func:`save_volume`; CorruptFileError if it is damaged.

    With ``mmap`` (default: :func:`mmap_enabled`) the labels are a read-only memory map of the volume's mapped
    copy, written from the verified entry the first time (see the module docstring); else a private array.
    """
    path = Path(path)
    if not (mmap_enabled() if mmap is None else mmap):
        return _load_volume_npz(path)
    raw, meta = _mapped_paths(path)
    source = _stored_digest(path)
    vol = _map(raw, meta, source)
    if vol is not None:
        return vol
    private = _load_volume_npz(path)  # verifies the entry's digest
    try:
        _write_mapped(raw, meta, private, source)
    except OSError as exc:  # a read-only or full cache: the private copy still serves
        warnings.warn(f"cannot write the mapped copy {raw} ({exc}); using a private copy", RuntimeWarning,
                      stacklevel=2)
        return private
    return _map(raw, meta, source) or private


def mapped_files(root: str | os.PathLike[str] | None = None) -> list[tuple[Path, int, float]]:
    """The mapped copies under the cache: ``(labels file, bytes, last use time)``, least recently used first."""
    out = []
    for raw in (cache_dir(root) / "anatomy").glob(f"*/*{MAPPED_SUFFIX}"):
        meta = raw.with_name(raw.name.removesuffix(MAPPED_SUFFIX) + _META_SUFFIX)
        try:
            used = meta.stat().st_mtime if meta.exists() else raw.stat().st_mtime
            out.append((raw, raw.stat().st_size, used))
        except FileNotFoundError:  # removed meanwhile by another process
            continue
    return sorted(out, key=lambda t: t[2])


def prune_mapped(
    budget_bytes: int, *, keep: Path | None = None, root: str | os.PathLike[str] | None = None,
    older_than_s: float | None = None,
) -> tuple[int, int]:
    """Remove mapped copies, least recently used first, until they fit ``budget_bytes`` (and all unused for
    ``older_than_s`` seconds); ``keep`` is never removed. Returns (files, bytes) removed. A process that maps a
    removed file keeps its mapping; the next load writes the copy again."""
    files = mapped_files(root)
    total = sum(n for _, n, _ in files)
    removed = freed = 0
    now = time.time()
    for raw, n, used in files:
        stale = older_than_s is not None and now - used > older_than_s
        if (total <= budget_bytes and not stale) or (keep is not None and raw == Path(keep)):
            continue
        raw.unlink(missing_ok=True)
        raw.with_name(raw.name.removesuffix(MAPPED_SUFFIX) + _META_SUFFIX).unlink(missing_ok=True)
        total -= n
        removed += 1
        freed += n
    return removed, freed
