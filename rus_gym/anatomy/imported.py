"""Imported subjects (CTs, label maps) as directories on disk, and the ids the envs know them by.

An imported subject directory (written by :func:`save_imported`, e.g. by ``python -m rus_gym.anatomy import-ct``)::

    subject.json     format, name, keypoints and joints (body frame, m), the import's record
    labels.npz       the body-frame label volume (the disk cache's format: compressed, with a SHA-256 digest)
    labels.nii.gz    the same labels as NIfTI (RAS+ mm) with mapping.json, for viewers such as ITK-SNAP

:func:`register` gives a directory a deterministic negative id (from its content, so every process — an env's
subprocess workers, a rerun — agrees on it); :func:`rus_gym.anatomy.make_subject` then loads it like a
virtual subject, and ``gymnasium.make("RusCardiac-v0", subjects=[DIR])`` registers the directory itself.
An imported subject has every scan window of a virtual one (:data:`WINDOWS`), each served by the imported
volume itself at the CT's resolution (no finer window volumes exist).
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path
from typing import Any, Final

import numpy as np

from rus_gym.anatomy.subject import Subject
from rus_gym.anatomy.volume import LabelVolume
from rus_gym.errors import CorruptFileError

__all__ = [
    "FORMAT",
    "WINDOWS",
    "import_windows",
    "imported_path",
    "is_imported",
    "load_imported",
    "register",
    "save_imported",
    "subject_arg",
    "subject_key",
    "subject_seed",
]

FORMAT: Final = "rus_gym-imported-subject-1"
WINDOWS: Final = ("cardiac", "liver", "kidney", "thyroid", "forearm", "femoral")
"""The scan windows of a virtual human (:func:`rus_gym.anatomy.subject.human_windows`)."""

ID_BASE: Final = 1_000_000
"""Imported ids are −(ID_BASE + a content hash): far below the phantoms' −1, −2, …"""

_REGISTRY: dict[int, tuple[Path, str]] = {}  # id → (directory, content digest at registration)
_LOADED: dict[int, Subject] = {}
_LOCK = threading.Lock()


def import_windows() -> dict[str, tuple[str, ...]]:
    """Window groups of an imported subject: every :data:`WINDOWS` entry, served by the coarse volume only."""
    return {w: () for w in WINDOWS}


def save_imported(subject: Subject, directory: str | Path, info: dict[str, Any] | None = None) -> Path:
    """Write ``subject`` (an import: coarse volume, keypoints) as an imported subject directory; returns it."""
    from rus_gym.anatomy.cache import save_volume
    from rus_gym.anatomy.nifti import save_nifti
    from rus_gym.files import write_atomic

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    save_volume(d / "labels.npz", subject.coarse)
    save_nifti(subject.coarse, d / "labels.nii.gz", d / "mapping.json")
    doc = {
        "format": FORMAT,
        "name": subject.name,
        "keypoints": _nullable(subject.keypoints),
        "joints": _nullable(subject.joints),
        "landmarks": {k: np.asarray(v, dtype=float).tolist() for k, v in subject.landmarks.items()},
        "info": info or {},
    }
    write_atomic(d / "subject.json", json.dumps(doc, indent=1, default=str).encode())
    return d


def _nullable(a: np.ndarray) -> list[list[float | None]]:
    """Rows of ``a`` with NaN as ``None`` (JSON null)."""
    return [[float(v) if np.isfinite(v) else None for v in row] for row in np.asarray(a, dtype=np.float64)]


def _digest(d: Path) -> str:
    h = hashlib.sha256()
    for n in ("subject.json", "labels.npz"):
        h.update((d / n).read_bytes())
    return h.hexdigest()


def _check_dir(path: str | os.PathLike[str]) -> Path:
    d = Path(path)
    if d.is_file() and d.name == "subject.json":
        d = d.parent
    if not (d / "subject.json").is_file() or not (d / "labels.npz").is_file():
        raise FileNotFoundError(
            f"subject={str(path)!r} is not an imported subject directory (subject.json and labels.npz); "
            "make one with: python -m rus_gym.anatomy import-ct CT.nii.gz --out DIR"
        )
    return d.resolve()


def register(path: str | os.PathLike[str]) -> int:
    """The id of the imported subject directory ``path`` (registered in this process; the same in every
    process for the same content)."""
    d = _check_dir(path)
    digest = _digest(d)
    sid = -(ID_BASE + int(digest[:12], 16) % 10**9)
    with _LOCK:
        _REGISTRY[sid] = (d, digest)
    return sid


def is_imported(subject_id: int) -> bool:
    return int(subject_id) in _REGISTRY


def imported_path(subject_id: int) -> Path:
    try:
        return _REGISTRY[int(subject_id)][0]
    except KeyError:
        raise KeyError(f"subject id {subject_id} is not a registered imported subject; register(DIR) first") from None


def load_imported(path: str | os.PathLike[str], subject_id: int | None = None) -> Subject:
    """The :class:`Subject` of an imported subject directory (its id: ``subject_id`` or :func:`register`'s)."""
    from rus_gym.anatomy.cache import load_volume
    from rus_gym.anatomy.nifti import heightmap_from_volume

    d = _check_dir(path)
    sid = register(d) if subject_id is None else int(subject_id)
    with _LOCK:
        if sid in _LOADED:
            return _LOADED[sid]
    try:
        doc = json.loads((d / "subject.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CorruptFileError(f"{d / 'subject.json'} is not readable JSON ({exc})") from exc
    if doc.get("format") != FORMAT:
        raise CorruptFileError(f"{d / 'subject.json'} has format {doc.get('format')!r}; allowed: {FORMAT!r}")
    vol: LabelVolume = load_volume(d / "labels.npz")

    def arr(key: str) -> np.ndarray:
        a = np.array([[np.nan if v is None else float(v) for v in row] for row in doc[key]], dtype=np.float64)
        if a.shape != (17, 3):
            raise CorruptFileError(f"{d / 'subject.json'}: {key} has shape {a.shape}; allowed: (17, 3)")
        return a

    s = Subject(id=sid, name=str(doc.get("name", d.name)), params=None, heightmap=heightmap_from_volume(vol),
                keypoints=arr("keypoints"), joints=arr("joints"), coarse=vol, windows={}, groups=import_windows(),
                landmarks={k: np.asarray(v, dtype=np.float64) for k, v in (doc.get("landmarks") or {}).items()})
    with _LOCK:
        _LOADED[sid] = s
    return s


def subject_seed(subject_id: int) -> int:
    """A non-negative seed for a subject's generators: the id itself for virtual subjects (ids ≥ 0)."""
    return int(subject_id) % (2**63)


def subject_key(subject_id: int) -> str:
    """What a subject's body is, for cache keys: the anatomy cache key of a virtual subject or a bench phantom, the
    content digest of an imported one."""
    if is_imported(subject_id):
        return "imported-" + _REGISTRY[int(subject_id)][1]  # the digest read at registration, not re-read
    from rus_gym.anatomy import draw_params
    from rus_gym.anatomy.cache import cache_key
    from rus_gym.anatomy.phantoms import PHANTOM_IDS

    for name, pid in PHANTOM_IDS.items():
        if int(subject_id) == pid:
            return cache_key("phantom", {"name": name})

    return cache_key("human", draw_params(subject_id).as_dict())


def subject_arg(spec: str | int) -> int:
    """A command line's subject: an integer id, or an imported subject directory (registered here)."""
    if isinstance(spec, int) or str(spec).lstrip("-").isdigit():
        return int(spec)
    if Path(spec).exists():
        return register(spec)
    raise FileNotFoundError(f"subject={spec!r} is neither a subject id nor an imported subject directory "
                            "(python -m rus_gym.anatomy import-ct CT.nii.gz --out DIR)")
