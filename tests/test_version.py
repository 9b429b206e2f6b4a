"""psdbake.__version__ comes from the installed package's metadata headers, read without
importlib.metadata's email parser: from a wheel's or editable install's METADATA, and from
an .egg-info's PKG-INFO when that is the distribution found first (a source tree with a
setuptools develop install, on sys.path first under ``python -m psdbake``)."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

_PRINT = "import sys; sys.path.insert(0, sys.argv[1]); import psdbake; print(psdbake.__version__)"


def _version_with_first_on_path(folder: Path) -> str:
    done = subprocess.run(
        [sys.executable, "-c", _PRINT, str(folder)], capture_output=True, text=True, check=True
    )
    return done.stdout.strip()


def test_version_is_the_installed_packages() -> None:
    assert _version_with_first_on_path(Path("/nonexistent")) == version("psdbake")


def test_version_from_an_egg_info_first_on_the_path(tmp_path: Path) -> None:
    """It printed 0.0.0+unknown: an .egg-info has no METADATA file."""
    info = tmp_path / "psdbake.egg-info"
    info.mkdir()
    (info / "PKG-INFO").write_text("Metadata-Version: 2.1\nName: psdbake\nVersion: 9.8.7\n")
    assert _version_with_first_on_path(tmp_path) == "9.8.7"
