"""Run the Khronos glTF-Validator (tests/node/validate.mjs) from tests.

Every test that needs it takes the ``node_tools`` fixture from ``conftest.py`` (which skips when
node or ``tests/node/node_modules`` is absent) and passes that folder here. One node process
validates any number of files, so batch them with :func:`validate_many` when a test checks many.

Severities follow the validator: 0 error, 1 warning, 2 info, 3 hint.
"""

from __future__ import annotations

import collections
import json
import subprocess
from collections.abc import Iterable
from pathlib import Path

NODE_DIR = Path(__file__).resolve().parent / "node"
SEVERITIES = {0: "error", 1: "warning", 2: "info", 3: "hint"}


def validate_many(paths: Iterable[str | Path], node_dir: Path = NODE_DIR) -> dict[Path, dict]:
    """Validator report (the validator's own JSON, as a dict) for each file, keyed by path.

    A file the validator could not start on gets ``{"fatal": message}``. Raises
    ``RuntimeError`` if node itself fails (the script never exits non-zero for a bad asset).
    """
    paths = [Path(p).resolve() for p in paths]
    if not paths:
        return {}
    proc = subprocess.run(
        ["node", str(node_dir / "validate.mjs"), *map(str, paths)],
        cwd=node_dir,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"validate.mjs failed ({proc.returncode}): {proc.stderr.strip()}")
    raw = json.loads(proc.stdout)
    return {p: raw[str(p)] for p in paths}


def summarize(report: dict) -> dict:
    """Counts and codes of one report: numErrors, numWarnings, numInfos, numHints, codes.

    ``codes`` is a Counter of (severity name, code), e.g. ("warning",
    "NODE_SKINNED_MESH_NON_ROOT"). A fatal report counts as one error with code "FATAL".
    """
    if "fatal" in report:
        return {
            "numErrors": 1,
            "numWarnings": 0,
            "numInfos": 0,
            "numHints": 0,
            "codes": collections.Counter({("error", "FATAL"): 1}),
        }
    issues = report["issues"]
    codes = collections.Counter((SEVERITIES[m["severity"]], m["code"]) for m in issues["messages"])
    return {
        "numErrors": issues["numErrors"],
        "numWarnings": issues["numWarnings"],
        "numInfos": issues["numInfos"],
        "numHints": issues["numHints"],
        "codes": codes,
    }


def validate(path: str | Path, node_dir: Path = NODE_DIR) -> dict:
    """:func:`summarize` of one file's report (see there for the keys)."""
    return summarize(validate_many([path], node_dir)[Path(path).resolve()])


def validator_codes(
    path: str | Path, node_dir: Path = NODE_DIR, severities: Iterable[str] = ("error", "warning")
) -> collections.Counter:
    """Counter of (severity, code) for the given severities (default: errors and warnings).

    The comparison a bake test wants: ``validator_codes(out) == validator_codes(inp)``.
    """
    wanted = set(severities)
    codes = validate(path, node_dir)["codes"]
    return collections.Counter({k: n for k, n in codes.items() if k[0] in wanted})
