"""psdbake.bake.sculpts.formats: sculpt readers and posed-mesh writers by extension."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from psdbake.bake.sculpts.formats import (
    read_positions,
    readable_suffixes,
    writable_suffixes,
    write_posed,
)
from psdbake.errors import InputError, SculptError

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
MORPHS = ROOT / "fixtures" / "morphs" / "morphs.glb"


def _grid() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(7)
    positions = rng.normal(size=(50, 3)) * [1.0, 2.0, 1e-3]
    triangles = rng.integers(0, 50, size=(40, 3))
    normals = rng.normal(size=(50, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return positions, triangles, normals


@pytest.mark.parametrize("suffix", [".obj", ".npy", ".glb"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_round_trip(tmp_path: Path, suffix: str, with_normals: bool) -> None:
    positions, triangles, normals = _grid()
    out = write_posed(
        tmp_path / f"posed{suffix}",
        positions,
        triangles,
        normals=normals if with_normals else None,
        header="test mesh\nline 2",
    )
    back = read_positions(out, expected_vertices=len(positions))
    assert back.dtype == np.float64 and back.shape == positions.shape
    np.testing.assert_allclose(back, positions.astype(np.float32), rtol=1e-7, atol=0)


def test_obj_layout(tmp_path: Path) -> None:
    positions, triangles, normals = _grid()
    text = write_posed(tmp_path / "a.obj", positions, triangles, header="from x.glb").read_text()
    lines = text.splitlines()
    assert lines[0] == "# from x.glb"
    faces = [ln for ln in lines if ln.startswith("f ")]
    assert len(faces) == len(triangles)
    assert faces[0] == "f " + " ".join(str(i + 1) for i in triangles[0])
    text = write_posed(tmp_path / "b.obj", positions, triangles, normals=normals).read_text()
    assert sum(ln.startswith("vn ") for ln in text.splitlines()) == len(positions)
    a, b, c = triangles[0] + 1
    assert f"f {a}//{a} {b}//{b} {c}//{c}" in text


def test_npy_is_float32(tmp_path: Path) -> None:
    positions, triangles, _ = _grid()
    out = write_posed(tmp_path / "a.NPY", positions, triangles)
    arr = np.load(out)
    assert arr.dtype == np.float32 and arr.shape == (50, 3)


def test_obj_reader_ignores_everything_but_v(tmp_path: Path) -> None:
    path = tmp_path / "s.obj"
    path.write_text(
        "# c\nmtllib a.mtl\no thing\nv 1 2 3\nvt 0.5 0.5\nvn 0 0 1\n"
        "v 4 5 6 0.1 0.2 0.3\ng grp\nf 1/1/1 2/1/1 1/1/1\n"
    )
    np.testing.assert_array_equal(read_positions(path), [[1, 2, 3], [4, 5, 6]])


def test_gltf_reader_concatenates_primitives() -> None:
    positions = read_positions(MORPHS)
    assert positions.shape == (2 * 16 * 21, 3)
    assert positions[:, 0].min() == 0.0 and positions[:, 0].max() == pytest.approx(1.0)
    assert read_positions(ELBOW).shape == (960, 3)


def test_glb_output_passes_the_validator(tmp_path: Path, node_tools: Path) -> None:
    from gltf_validator import validate

    positions, _, normals = _grid()
    # non-degenerate triangles for the validator
    triangles = np.array([[i, i + 1, i + 2] for i in range(0, 45, 3)])
    out = write_posed(tmp_path / "p.glb", positions, triangles, normals=normals)
    s = validate(out, node_tools)
    assert (s["numErrors"], s["numWarnings"]) == (0, 0), s["codes"]


@pytest.mark.parametrize(
    "name, content, message",
    [
        ("bad.obj", "v 1 2 x\n", "line 1"),
        ("short.obj", "v 1 2\n", "line 1"),
        ("empty.obj", "# nothing\n", "no vertices"),
        ("nan.obj", "v 1 2 3\nv nan 0 0\n", "NaN"),
        ("bad.npy", "not numpy", "not a readable"),
        ("bad.glb", "not a glb", "glb|GLB|glTF"),
    ],
)
def test_unreadable_files_are_sculpt_errors(
    tmp_path: Path, name: str, content: str, message: str
) -> None:
    path = tmp_path / name
    path.write_text(content)
    with pytest.raises(SculptError, match=message) as info:
        read_positions(path)
    assert str(path) in str(info.value)


def test_npy_shape_and_dtype_checks(tmp_path: Path) -> None:
    for array, message in (
        (np.zeros((4, 2)), "shape"),
        (np.array(["a", "b"]), "real"),
        (np.array([[np.inf, 0, 0]]), "infinite"),
    ):
        path = tmp_path / "a.npy"
        np.save(path, array)
        with pytest.raises(SculptError, match=message):
            read_positions(path)


def test_vertex_count_and_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "a.npy"
    np.save(path, np.zeros((4, 3)))
    with pytest.raises(SculptError, match="has 4 vertices, the mesh has 5"):
        read_positions(path, expected_vertices=5)
    with pytest.raises(SculptError, match="no such file"):
        read_positions(tmp_path / "missing.obj")


def test_unknown_extension_lists_the_supported_ones(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"\.obj, \.npy, \.glb, \.gltf") as info:
        read_positions(tmp_path / "a.fbx")
    assert not isinstance(info.value, SculptError)
    with pytest.raises(InputError, match=r"use one of \.obj, \.npy, \.glb$"):
        write_posed(tmp_path / "a.gltf", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="folder does not exist"):
        write_posed(tmp_path / "no" / "a.obj", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    assert readable_suffixes() == [".obj", ".npy", ".glb", ".gltf"]
    assert writable_suffixes() == [".obj", ".npy", ".glb"]
