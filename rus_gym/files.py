"""Files written whole or not at all, and the provenance stamped into them.

:func:`write_atomic` is the project's one atomic file writer: the content goes to a temporary file in the
target's directory and is renamed over the target, so a reader (or a crash, or Ctrl-C) sees either the old
file or the new one, never half of one. :func:`provenance` is the one record of what produced a file: the git
commit of the source tree, whether it had uncommitted changes, and the package versions.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
from collections.abc import Callable, Iterable
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["git_state", "package_versions", "provenance", "read_json", "write_atomic"]

VERSION_PACKAGES = ("rus_gym", "numpy", "mujoco", "gymnasium", "stable_baselines3", "torch")
"""Packages whose versions :func:`provenance` records by default."""

_ROOT = Path(__file__).resolve().parents[1]


def write_atomic(path: str | os.PathLike[str], data: str | bytes | Callable[[Path], Any]) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename; returns the path.

    ``data``: text (written as is, no newline translation), bytes, or a function that writes the file at the
    temporary path it is given (e.g. ``model.save``, ``np.savez``). The temporary name ends with the target's
    name, so writers that add a missing suffix (SB3's ``.zip``, numpy's ``.npz``) leave it alone. Parent
    directories are created. On any failure the temporary file is removed and the target is untouched.
    """
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=p.parent, prefix=".tmp-", suffix=f"-{p.name}")
    tmp = Path(name)
    try:
        if callable(data):
            os.close(fd)
            data(tmp)
        elif isinstance(data, bytes):
            with os.fdopen(fd, "wb") as fb:
                fb.write(data)
        else:
            with os.fdopen(fd, "w", newline="") as ft:
                ft.write(data)
        os.replace(tmp, p)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return p


def read_json(path: str | os.PathLike[str], what: str) -> Any:
    """The JSON document in ``path``; ``FileNotFoundError`` when it is missing and
    :class:`rus_gym.errors.CorruptFileError` when it is not JSON text, each naming ``what`` (e.g. ``"keypoint
    file"``) and the path."""
    from rus_gym.errors import CorruptFileError

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what} {str(p)!r} does not exist")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"{what} {str(p)!r} is not valid JSON: {e}") from e


def _git(*args: str, root: Path) -> str | None:
    try:
        res = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=30,
                             check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout if res.returncode == 0 else None


def git_state(root: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """``{"commit": sha | None, "dirty": bool | None}`` of the git checkout at ``root`` (default: the one
    holding rus_gym); ``dirty`` means tracked files differ from the commit. ``None`` outside a checkout."""
    where = Path(root) if root is not None else _ROOT
    sha = _git("rev-parse", "HEAD", root=where)
    commit = sha.strip() or None if sha is not None else None
    if commit is None:
        return {"commit": None, "dirty": None}
    status = _git("status", "--porcelain", "--untracked-files=no", root=where)
    return {"commit": commit, "dirty": None if status is None else bool(status.strip())}


def package_versions(names: Iterable[str] = VERSION_PACKAGES) -> dict[str, str]:
    """Python's version and each named package's (``"not installed"`` when absent)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def provenance(packages: Iterable[str] = VERSION_PACKAGES) -> dict[str, Any]:
    """``{"commit", "dirty", "versions"}``: what produced a result file (see :func:`git_state`)."""
    return {**git_state(), "versions": package_versions(packages)}
