"""The locked Python toolchain (``requirements-dev.txt``, made by ``make lock``) agrees with
``pyproject.toml``, and the environment running the suite is that lock.

pyproject.toml keeps ranges (users install psdbake beside other packages); the lock pins
every package ``make test`` installs, so a green run stays green on a later day. These tests
fail when a range or an extra changes without a refreshed lock, and when the venv drifted
from the lock (a package upgraded by hand, a stale venv).
"""

from __future__ import annotations

import os
import platform
import re
import shlex
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.markers import Marker
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements-dev.txt"
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))

# The interpreters the lock is resolved for (`--universal --python-version 3.11`): the
# oldest supported one and a newer one, so markers on both sides are exercised.
ENVIRONMENTS = [
    {"python_version": "3.11", "python_full_version": "3.11.7"},
    {"python_version": "3.12", "python_full_version": "3.12.4"},
]
_LINE = re.compile(r"^(?P<name>[A-Za-z0-9._-]+)==(?P<version>[^\s;]+)\s*(?:;\s*(?P<marker>.+))?$")


def _lock() -> tuple[list[str], dict[str, list[tuple[Version, Marker | None]]], set[str]]:
    """(the compile command, name -> [(version, marker)], names pyproject asks for directly)."""
    command: list[str] = []
    pins: dict[str, list[tuple[Version, Marker | None]]] = {}
    direct: set[str] = set()
    current = ""
    for raw in LOCK.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if line.startswith("#    uv pip compile"):
            command = shlex.split(line.lstrip("# "))
        elif m := _LINE.match(line):
            current = canonicalize_name(m["name"])
            marker = Marker(m["marker"]) if m["marker"] else None
            pins.setdefault(current, []).append((Version(m["version"]), marker))
        elif "psdbake (pyproject.toml)" in line and current:
            direct.add(current)
    return command, pins, direct


def _requirements() -> list[Requirement]:
    project = PYPROJECT["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in project.get("optional-dependencies", {}).values():
        reqs += [Requirement(r) for r in extra]
    return reqs


def _pinned(pins, name: str, env: dict[str, str]) -> Version | None:
    chosen = [v for v, marker in pins.get(name, []) if marker is None or marker.evaluate(env)]
    assert len(chosen) <= 1, f"{name}: the lock pins several versions for {env}"
    return chosen[0] if chosen else None


def test_lock_covers_every_extra_of_pyproject() -> None:
    command, _, _ = _lock()
    assert command[:3] == ["uv", "pip", "compile"], "requirements-dev.txt has no uv header"
    extras = {command[i + 1] for i, word in enumerate(command) if word == "--extra"}
    declared = set(PYPROJECT["project"].get("optional-dependencies", {}))
    assert extras == declared, f"lock made with extras {extras}, pyproject has {declared}"
    assert "--universal" in command and "--python-version" in command


@pytest.mark.parametrize("env", ENVIRONMENTS, ids=lambda e: e["python_version"])
def test_every_range_of_pyproject_holds_its_locked_version(env: dict[str, str]) -> None:
    _, pins, _ = _lock()
    build = [Requirement(r) for r in PYPROJECT["build-system"]["requires"]]
    for req in _requirements() + build:
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        version = _pinned(pins, canonicalize_name(req.name), env)
        assert version is not None, f"{req.name} is in pyproject.toml but not in the lock"
        assert req.specifier.contains(version, prereleases=True), (
            f"{req.name}: pyproject asks {req.specifier}, the lock pins {version}: run make lock"
        )


def test_lock_has_no_direct_requirement_that_pyproject_dropped() -> None:
    _, _, direct = _lock()
    wanted = {canonicalize_name(r.name) for r in _requirements()}
    assert direct <= wanted, f"locked as psdbake's own but not in pyproject: {direct - wanted}"
    assert wanted <= direct, f"in pyproject but not locked as psdbake's own: {wanted - direct}"


@pytest.mark.skipif(
    os.environ.get("PSDBAKE_UNLOCKED") == "1", reason="make test-latest runs unlocked on purpose"
)
def test_the_running_environment_is_the_lock() -> None:
    _, pins, _ = _lock()
    env = {
        "python_version": f"{sys.version_info.major}.{sys.version_info.minor}",
        "python_full_version": platform.python_version(),
    }
    drift = []
    for name in pins:
        want = _pinned(pins, name, env)  # None: an entry for another platform or Python
        if want is None:
            continue
        try:
            have = Version(metadata.version(name))
        except metadata.PackageNotFoundError:
            drift.append(f"{name}: locked {want}, not installed")
            continue
        if have != want:
            drift.append(f"{name}: locked {want}, installed {have}")
    assert not drift, "the venv is not the lock (make clean test): " + "; ".join(drift)
