"""Fixtures of the eval tests: the toy envs, and headless Chromium + chromedriver for the browser test.

:func:`chromium_paths` finds ``/usr/bin/chromium`` and ``/usr/bin/chromedriver``; when they are absent
and the tests run as root it installs Debian's ``chromium`` and ``chromium-driver`` with apt-get, else the
browser test is skipped with the command to run.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import eval_toyenvs  # noqa: F401  (registers the toy env ids and policies)
import pytest

CHROMIUM_CANDIDATES = ("/usr/bin/chromium", "/usr/bin/chromium-browser")
CHROMEDRIVER_CANDIDATES = ("/usr/bin/chromedriver",)
DEBIAN_PACKAGES = ("chromium", "chromium-driver")
INSTALL_COMMAND = "sudo apt-get update && sudo apt-get install -y " + " ".join(DEBIAN_PACKAGES)


def find_chromium() -> tuple[str, str] | None:
    """``(chromium, chromedriver)`` executables if both are installed, else None."""
    browser = next((p for p in CHROMIUM_CANDIDATES if os.access(p, os.X_OK)), None) or shutil.which(
        "chromium"
    )
    driver = next((p for p in CHROMEDRIVER_CANDIDATES if os.access(p, os.X_OK)), None) or shutil.which(
        "chromedriver"
    )
    return (browser, driver) if browser and driver else None


def _apt_install() -> str:
    """Install the Debian packages (``apt-get update`` first if the plain install fails); returns the log."""
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", *DEBIAN_PACKAGES]
    run = subprocess.run(install, capture_output=True, text=True, env=env, timeout=1200)
    log = run.stdout[-2000:] + run.stderr[-2000:]
    if run.returncode != 0:
        subprocess.run(["apt-get", "update"], capture_output=True, text=True, env=env, timeout=600)
        run = subprocess.run(install, capture_output=True, text=True, env=env, timeout=1200)
        log = run.stdout[-2000:] + run.stderr[-2000:]
    return log


@pytest.fixture(scope="session")
def chromium_paths() -> tuple[str, str]:
    """Paths of Chromium and chromedriver, installing them as root when missing, else skip."""
    found = find_chromium()
    if found:
        return found
    if hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get"):
        log = _apt_install()
        found = find_chromium()
        if found:
            return found
        pytest.skip(f"installing {' '.join(DEBIAN_PACKAGES)} failed; run: {INSTALL_COMMAND}\n{log}")
    pytest.skip(f"headless Chromium and chromedriver are not installed; run: {INSTALL_COMMAND}")


@pytest.fixture
def chrome_profile(tmp_path: Path) -> Path:
    """A fresh, empty Chromium user-data directory."""
    d = tmp_path / "chrome-profile"
    d.mkdir()
    return d
