"""Authored normals (no standard recipe): the NORMAL deltas' error is measured, and the
bake warns only where it is measurably off (issue 26, item 5; bake/targets/fallback.py).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.bake.targets.fallback import WARN_DEG, fallback_angle
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.document import load, save

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow"


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_fallback_angle_is_zero_for_recipe_normals_and_grows_with_the_authoring() -> None:
    rng = np.random.default_rng(3)
    recipe = unit(rng.normal(size=(200, 3)))
    turn = Rotation.from_rotvec(rng.normal(size=(200, 3)) * 0.3)
    delta = turn.apply(recipe) - recipe  # each recipe normal turned by up to ~30 degrees
    assert fallback_angle(recipe, recipe, delta) < 1e-6  # the recipe's own normals: exact
    angles = []
    for tilt in (2.0, 10.0, 40.0):
        authored = Rotation.from_rotvec(np.cross(recipe, [0.0, 0.0, 1.0])).apply(recipe)
        authored = unit(recipe + np.radians(tilt) * (authored - recipe))
        angles.append(fallback_angle(authored, recipe, delta))
    assert 0.0 < angles[0] < angles[1] < angles[2]
    assert fallback_angle(recipe, recipe, np.zeros_like(delta)) == 0.0  # nothing moves


def tilted_elbow(tmp_path: Path, degrees: float) -> Path:
    """The elbow fixture with every stored normal tilted ``degrees`` towards +x (the
    bone axis): authored normals no recipe reproduces."""
    doc = load(ELBOW / "elbow.glb")
    index = doc.json["meshes"][0]["primitives"][0]["attributes"]["NORMAL"]
    normals = read_accessor(doc, index)
    axis = np.cross(normals, [1.0, 0.0, 0.0])
    tilted = Rotation.from_rotvec(unit(axis) * np.radians(degrees)).apply(normals)
    acc = doc.json["accessors"][index]
    view = doc.json["bufferViews"][acc["bufferView"]]
    assert view.get("byteStride", 12) == 12
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    data = tilted.astype("<f4").tobytes()
    doc.buffers[view["buffer"]][start : start + len(data)] = data
    out = tmp_path / f"tilted_{degrees:g}.glb"
    save(doc, out)
    return out


def spec_for(tmp_path: Path) -> Path:
    spec = tmp_path / "elbow.psd.yaml"
    text = (ELBOW / "elbow.psd.yaml").read_text()
    spec.write_text(text.replace("sculpt: sculpts/", f"sculpt: {ELBOW}/sculpts/"))
    return spec


def normal_warnings(report) -> list[str]:
    return [w for w in report.warnings if "normals match no standard recipe" in w]


@pytest.mark.parametrize(("degrees", "warned"), [(1.0, False), (45.0, True)])
def test_authored_normals_are_warned_only_when_the_fallback_is_off(
    tmp_path: Path, degrees: float, warned: bool
) -> None:
    glb = tilted_elbow(tmp_path, degrees)
    report = bake_file(glb, spec_for(tmp_path), tmp_path / "out.glb")
    found = normal_warnings(report)
    assert bool(found) == warned, found
    if warned:
        (line,) = found
        assert "deg from the authored normals turned with the surface" in line
        angle = float(line.split("up to ")[1].split(" deg")[0])
        assert angle > WARN_DEG
        assert "export the mesh with normals its DCC recomputes" in line
