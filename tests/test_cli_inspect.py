"""``psdbake inspect``: the human view and the documented JSON (schema v1)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import sample_files, sample_params
from typer.testing import CliRunner

from psdbake.app.cli import app

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = {
    n: ROOT / "fixtures" / n / f"{n}.glb" for n in ("elbow", "shoulder", "finger", "morphs")
}
runner = CliRunner()

TOP_KEYS = {
    "psdbake_inspect",
    "file",
    "format",
    "asset",
    "counts",
    "extensions_used",
    "extensions_required",
    "meshes",
    "skins",
    "animations",
}
MESH_KEYS = {
    "index",
    "name",
    "vertices",
    "triangles",
    "nodes",
    "skins",
    "primitives",
    "morph_targets",
    "target_names_from_file",
    "psdbake",
}
PRIM_KEYS = {
    "index",
    "vertices",
    "triangles",
    "first_vertex",
    "mode",
    "indexed",
    "material",
    "attributes",
    "target_attributes",
}
JOINT_KEYS = {
    "name", "node", "children", "rest_rotation", "rest_euler_deg", "bone_axis",
    "parent", "world_position", "motion",
}  # fmt: skip
SKIN_KEYS = {"index", "name", "joint_count", "inverse_bind_matrices", "skeleton", "joints"}
ANIM_KEYS = {"index", "name", "start", "duration", "keyframes", "interpolations", "channels"}
CHANNEL_KEYS = {"node", "node_index", "path", "interpolation", "keyframes", "start", "end"}


def inspect_json(path: Path) -> dict:
    result = runner.invoke(app, ["inspect", str(path), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _joints(forest: list[dict]) -> list[dict]:
    out = []
    for j in forest:
        out.append(j)
        out.extend(_joints(j["children"]))
    return out


def check_schema(data: dict) -> None:
    assert set(data) == TOP_KEYS and data["psdbake_inspect"] == 1
    for mesh in data["meshes"]:
        assert set(mesh) == MESH_KEYS
        assert mesh["vertices"] == sum(p["vertices"] for p in mesh["primitives"])
        assert mesh["triangles"] == sum(p["triangles"] for p in mesh["primitives"])
        for prim in mesh["primitives"]:
            assert set(prim) == PRIM_KEYS
    for skin in data["skins"]:
        assert set(skin) == SKIN_KEYS
        assert len(_joints(skin["joints"])) == skin["joint_count"]
        assert all(set(j) == JOINT_KEYS for j in _joints(skin["joints"]))
    for anim in data["animations"]:
        assert set(anim) == ANIM_KEYS
        for ch in anim["channels"]:
            assert set(ch) == CHANNEL_KEYS
            assert anim["start"] <= ch["start"] <= ch["end"] <= anim["duration"]


def test_elbow_json() -> None:
    data = inspect_json(FIXTURES["elbow"])
    check_schema(data)
    assert data["format"] == "glb"
    (mesh,) = data["meshes"]
    assert (mesh["name"], mesh["vertices"], mesh["skins"], mesh["nodes"]) == (
        "Arm",
        960,
        [0],
        ["Arm"],
    )
    assert mesh["primitives"][0]["attributes"] == ["JOINTS_0", "NORMAL", "POSITION", "WEIGHTS_0"]
    (skin,) = data["skins"]
    rest = {"rest_rotation": [0.0, 0.0, 0.0, 1.0], "rest_euler_deg": [0.0, 0.0, 0.0]}
    assert skin["joints"] == [  # fmt: skip
        {
            "name": "upperarm",
            "node": 1,
            "children": [
                {
                    "name": "lowerarm",
                    "node": 2,
                    "children": [],
                    **rest,
                    "bone_axis": None,
                    "parent": "upperarm",
                    "world_position": [1.0, 0.0, 0.0],
                    # Flex bends it 0 -> 120 -> 0 degrees about +z (fixtures/rigs.py)
                    "motion": [
                        {
                            "clip": "Flex",
                            "axis": [0.0, 0.0, 1.0],
                            "low_deg": 0.0,
                            "high_deg": 120.0,
                            "hinge": 1.0,
                        }
                    ],
                }
            ],
            **rest,
            "bone_axis": [1.0, 0.0, 0.0],  # the arm lies along +x
            "parent": None,
            "world_position": [0.0, 0.0, 0.0],
            "motion": [],
        }
    ]
    (anim,) = data["animations"]
    assert (anim["name"], anim["duration"], anim["keyframes"]) == ("Flex", 2.0, 9)
    assert anim["channels"] == [
        {
            "node": "lowerarm",
            "node_index": 2,
            "path": "rotation",
            "interpolation": "LINEAR",
            "keyframes": 9,
            "start": 0.0,
            "end": 2.0,
        }
    ]


def test_morphs_json() -> None:
    data = inspect_json(FIXTURES["morphs"])
    check_schema(data)
    (mesh,) = data["meshes"]
    assert [t["name"] for t in mesh["morph_targets"]] == ["bulge", "flatten"]
    assert mesh["target_names_from_file"] is True
    assert [p["first_vertex"] for p in mesh["primitives"]] == [0, 336]
    assert [p["material"] for p in mesh["primitives"]] == ["Skin", "Cloth"]
    assert "COLOR_0" in mesh["primitives"][1]["attributes"]
    assert mesh["primitives"][0]["target_attributes"] == [["NORMAL", "POSITION"]] * 2
    paths = sorted(c["path"] for c in data["animations"][0]["channels"])
    assert paths == ["rotation", "weights"]


def test_finger_joint_tree_is_nested() -> None:
    data = inspect_json(FIXTURES["finger"])
    chain, node = [], data["skins"][0]["joints"]
    while node:
        (j,) = node
        chain.append(j["name"])
        node = j["children"]
    assert chain == ["hand", "finger_proximal", "finger_middle", "finger_distal"]


@pytest.mark.parametrize("name", list(FIXTURES))
def test_human_view(name: str) -> None:
    result = runner.invoke(app, ["inspect", str(FIXTURES[name])])
    assert result.exit_code == 0, result.output
    data = inspect_json(FIXTURES[name])
    for word in (
        "OVERVIEW",
        "MESHES",
        "PRIMITIVES",
        "SKIN 0",
        "ANIMATIONS",
        data["meshes"][0]["name"],
        data["animations"][0]["name"],
    ):
        assert word in result.stdout
    for joint in _joints(data["skins"][0]["joints"]):
        assert joint["name"] in result.stdout
    if name == "morphs":
        assert "MORPH TARGETS" in result.stdout and "flatten" in result.stdout


def test_json_is_deterministic() -> None:
    a = runner.invoke(app, ["inspect", str(FIXTURES["shoulder"]), "--json"]).stdout
    b = runner.invoke(app, ["inspect", str(FIXTURES["shoulder"]), "--json"]).stdout
    assert a == b


@pytest.mark.parametrize("path", sample_params(sample_files()))
def test_inspect_every_sample(path: Path, samples_dir: Path) -> None:
    data = inspect_json(path)
    check_schema(data)
    assert data["format"] == path.suffix[1:]
    result = runner.invoke(app, ["inspect", str(path)])
    assert result.exit_code == 0, result.output


def test_samples_known_facts(samples_dir: Path) -> None:
    fox = inspect_json(samples_dir / "Fox" / "glTF-Binary" / "Fox.glb")
    assert [a["name"] for a in fox["animations"]] == ["Survey", "Walk", "Run"]
    assert fox["skins"][0]["joint_count"] == 24
    recursive = inspect_json(
        samples_dir / "RecursiveSkeletons" / "glTF-Binary" / "RecursiveSkeletons.glb"
    )
    assert len(recursive["skins"]) == 84 and len(recursive["meshes"][0]["skins"]) == 84
    morph = inspect_json(samples_dir / "MorphPrimitivesTest" / "glTF" / "MorphPrimitivesTest.gltf")
    assert len(morph["meshes"][0]["primitives"]) == 2
    assert morph["meshes"][0]["morph_targets"]
