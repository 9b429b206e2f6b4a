"""The normals fallback against Blender's own normals on a mesh with custom split normals.

tests/blender/custom_normals.py (Blender 5.0 as a Python module, the Blender venv) builds
a tube whose custom normals are the radial ones tilted by TILT degrees towards the tube's
axis (no recipe reproduces them), sculpts it (a bend of up to 60 degrees and a bulge) and
writes Blender's evaluated normals of the sculpt: Blender keeps custom normals in each
corner's fan space, so they turn with the surface (the truth an artist sees in Blender).

psdbake's fallback for such a mesh (:mod:`psdbake.bake.targets.fallback`) writes NORMAL
deltas of the closest recipe N: n' = normalize(n_s + N(p + d) - N(p)); its meter,
``fallback_angle``, compares n' with the stored normal turned by the smallest rotation
taking N(p) to N(p + d), and the bake warns above ``WARN_DEG``. Measured here, per tilt
(max over the vertices of the angle to Blender's normals, degrees):

- ``fallback``: n' against Blender;
- ``meter``: what the bake's meter reports for the same target;
- ``turned``: the meter's reference (the turned stored normal) against Blender;
- ``exporter``: Blender's own glTF export (its morph NORMAL delta added to the stored
  normal) against Blender.

Measured (bpy 5.0.1, 2026-12-25; max / mean degrees against Blender):

| tilt | fallback (psdbake) | meter (the warning's figure) | turned reference | Blender's export |
|---:|---:|---:|---:|---:|
| 0 (a recipe: no fallback) | 6.93 / 0.20 | 0.0003 | 6.93 | 0.004 |
| 5 | 8.95 / 1.27 | 8.80 | 8.18 | 0.004 |
| 20 | 38.6 / 5.15 | 39.3 | 31.6 | 0.005 |

Without a tilt the 6.9 degrees are Blender's quad normals: at the top ring, where the
sculpt bends the quads out of plane, Blender's face normal of a quad is not the mean of
its two triangles' (psdbake sees triangles); elsewhere the angle-weighted recipe agrees.
With a tilt, Blender turns the custom normal in its corner's fan space (including the
twist of the fan's reference edge), not by the smallest rotation: the meter's reference
is itself 8-32 degrees from Blender's normals, yet its figure reads the fallback's true
error within a degree at both tilts, so the warning says by how much, truthfully.

Asserted: Blender's own export reproduces the truth (EXPORT_DEG: the truth is what a glTF
viewer shows), no warning without a tilt and the mean error there within QUAD_MEAN_DEG,
and with a tilt the warning fires and its figure is the true error within METER_DEG.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from psdbake.bake.targets.fallback import WARN_DEG, fallback_angle
from psdbake.bake.targets.normals import normalize, vertex_normals
from psdbake.bake.targets.scheme import detect_normal_scheme
from psdbake.gltf.document import load
from psdbake.rig.mesh import read_mesh

pytestmark = [pytest.mark.blender, pytest.mark.slow]

SCRIPT = ROOT / "tests" / "blender" / "custom_normals.py"
TILTS = (0.0, 5.0, 20.0)
#: Blender's glTF export (its morph NORMAL) against its own evaluated normals (degrees)
EXPORT_DEG = 0.01
#: the meter's figure against the fallback's true error (degrees)
METER_DEG = 1.0
#: no tilt: mean angle of the recipe's deltas to Blender's (quads bent out of plane)
QUAD_MEAN_DEG = 0.3


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a, b = normalize(a), normalize(b)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))


def _measure(folder: Path) -> dict[str, float]:
    truth = np.load(folder / "truth.npz")
    doc = load(folder / "tube.glb")
    mesh = read_mesh(doc, 0)
    # glTF vertex order -> Blender's: the exporter may reorder (never split: no UVs here)
    key = {tuple(np.round(p, 5)): i for i, p in enumerate(truth["base"])}
    order = np.array([key[tuple(np.round(p, 5))] for p in mesh.positions])
    base, stored = mesh.positions, mesh.normals
    sculpt, blender = truth["sculpt"][order], truth["normals"][order]
    scheme = detect_normal_scheme(base, mesh.triangles, stored)
    recipe = lambda p: vertex_normals(  # noqa: E731
        p, mesh.triangles, weighting=scheme.weighting, weld=scheme.weld
    )
    n0, n1 = recipe(base), recipe(sculpt)
    delta = n1 - n0
    fallback = normalize(stored + delta)
    c = np.sum(n0 * n1, axis=1, keepdims=True)
    k = np.cross(n0, n1)
    turned = c * stored + np.cross(k, stored) + k * np.sum(k * stored, 1, keepdims=True) / (1 + c)
    exported = normalize(stored + mesh.targets[0]["NORMAL"]) if mesh.targets else stored
    return {
        "recipe_max_deg": scheme.max_angle_deg,
        "fallback": float(_angles(fallback, blender).max()),
        "fallback_mean": float(_angles(fallback, blender).mean()),
        "meter": fallback_angle(stored, n0, delta),
        "turned": float(_angles(turned, blender).max()),
        "exporter": float(_angles(exported, blender).max()),
    }


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory, blender_python: Path) -> dict:
    out = {}
    for tilt in TILTS:
        folder = tmp_path_factory.mktemp(f"tilt{tilt:g}")
        run = subprocess.run(
            [str(blender_python), str(SCRIPT), str(folder), str(tilt)],
            capture_output=True, text=True, timeout=600, check=False,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr[-2000:]
        out[tilt] = _measure(folder)
    print(json.dumps(out, indent=1))  # the figures docs/defaults.md quotes (pytest -s)
    return out


def test_blenders_export_is_the_truth(measured: dict) -> None:
    assert all(m["exporter"] <= EXPORT_DEG for m in measured.values()), measured


def test_without_a_tilt_no_warning_and_the_recipe_agrees(measured: dict) -> None:
    m = measured[0.0]
    assert m["meter"] <= WARN_DEG / 100, m
    assert m["fallback_mean"] <= QUAD_MEAN_DEG, m


@pytest.mark.parametrize("tilt", [t for t in TILTS if t > 0])
def test_the_warning_says_how_far_off_blender_is(measured: dict, tilt: float) -> None:
    m = measured[tilt]
    assert m["meter"] > WARN_DEG, m
    assert abs(m["meter"] - m["fallback"]) <= METER_DEG, m
