"""The fast paths of issue 11 give the bits of the code they replaced, on any core count.

Each fast path (one skin-inversion pass for every example, blend matrices from a sparse
product, normal sums through a sparse incidence, streamed saves, memory-mapped sculpts) is
compared bit for bit (``np.array_equal``, not a tolerance) with a straightforward
reference written here the way the replaced code computed it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tube_mesh import tube

from psdbake.bake.curves.frames import largest_moves as _largest_moves
from psdbake.bake.pipeline import bake_file
from psdbake.bake.sculpts.formats import map_positions, read_positions
from psdbake.bake.targets import normals
from psdbake.errors import SculptError
from psdbake.gltf.container import build_glb, glb_parts
from psdbake.gltf.document import load, save, to_glb_bytes
from psdbake.rig.inversion import invert_lbs, invert_lbs_many
from psdbake.rig.skinning import blend_matrices

ROOT = Path(__file__).resolve().parent.parent


def _rig(seed: int, v: int = 3000, j: int = 6, k: int = 4, examples: int = 5):
    """Random skin (some zero weights, repeated joints), per-example joint matrices with a
    few strongly twisted blends (so the damped path runs), sculpts near the skinned mesh."""
    rng = np.random.default_rng(seed)
    mats = np.tile(np.eye(4), (examples, j, 1, 1))
    mats[:, :, :3, :3] = (
        Rotation.random(examples * j, random_state=seed).as_matrix().reshape(examples, j, 3, 3)
    )
    mats[:, :, :3, 3] = rng.normal(0, 1, (examples, j, 3))
    joints = rng.integers(0, j, (v, k))
    joints[::7, 1] = joints[::7, 0]  # a joint listed twice
    weights = rng.uniform(0, 1, (v, k))
    weights[rng.uniform(size=(v, k)) < 0.3] = 0.0
    weights[:, 0] += 0.05
    weights /= weights.sum(axis=1, keepdims=True)
    weights[5] = 0.0  # a vertex with no weight at all: cond inf, delta 0
    positions = rng.normal(0, 1, (v, 3))
    sculpts = []
    for e in range(examples):
        skinned = np.einsum("vk,vkab->vab", weights, mats[e][joints])[:, :3]
        posed = np.einsum("vab,vb->va", skinned[:, :, :3], positions) + skinned[:, :, 3]
        noise = rng.normal(0, 1e-3, (v, 3)) * (rng.uniform(size=(v, 1)) < 0.5)
        sculpts.append((posed + noise).astype(np.float32))
    # 180-degree opposite twists on two joints: near-singular 50/50 blends
    mats[:, 1, :3, :3] = Rotation.from_euler("x", 179.99, degrees=True).as_matrix()
    mats[:, 2, :3, :3] = Rotation.from_euler("x", -179.99, degrees=True).as_matrix()
    joints[:20, :2] = [1, 2]
    weights[:20] = [0.5, 0.5, 0.0, 0.0]
    return positions, joints, weights, mats, sculpts


def _reference_blend(joints, weights, mats):
    safe = np.where(weights != 0, joints, 0)
    return np.einsum("vk,vkab->vab", weights, mats[:, :3, :][safe])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blend_matrices_keep_the_gather_bits(seed: int) -> None:
    p, joints, weights, mats, _ = _rig(seed)
    assert np.array_equal(
        blend_matrices(joints, weights, mats[0], chunk=777),
        _reference_blend(joints, weights, mats[0]),
    )


@pytest.mark.parametrize("floor", [0.0, 1e-4])
def test_one_pass_equals_one_inversion_per_example_on_any_thread_count(floor: float) -> None:
    p, joints, weights, mats, sculpts = _rig(3)
    single = [
        invert_lbs(s.astype(np.float64), p, joints, weights, mats[e], floor=floor)
        for e, s in enumerate(sculpts)
    ]
    assert any(r.count for _, r in single)  # the damped path ran
    for workers, chunk in ((1, None), (2, 129), (3, 1000)):
        many = invert_lbs_many(
            sculpts,
            [p] * len(sculpts),
            joints,
            weights,
            mats,
            floor=floor,
            workers=workers,
            chunk=chunk,
        )
        for (d1, r1), (d2, r2) in zip(single, many, strict=True):
            assert np.array_equal(d1, d2)
            assert np.array_equal(r1.condition, r2.condition, equal_nan=True)
            assert np.array_equal(r1.regularized, r2.regularized)
            assert (r1.max_residual, r1.zero_residual) == (r2.max_residual, r2.zero_residual)


def test_one_pass_condition_is_the_2_norm_condition() -> None:
    p, joints, weights, mats, sculpts = _rig(4, v=400)
    ((_, report),) = invert_lbs_many(sculpts[:1], [p], joints, weights, mats[:1])
    lin = _reference_blend(joints, weights, mats[0])[:, :, :3]
    sv = np.linalg.svd(lin, compute_uv=False)
    with np.errstate(divide="ignore"):
        expected = sv[:, 0] / sv[:, 2]
    finite = np.isfinite(expected) & (expected < 1e6)
    # the closed-form eigenvalues (arccos of a cubic's discriminant) carry ~1e-6 relative
    # error here; the replaced code's were 9e-7 on the same data
    np.testing.assert_allclose(report.condition[finite], expected[finite], rtol=3e-6)


def _mesh(seed: int):
    rng = np.random.default_rng(seed)
    p, tri = tube(24)
    tri = np.concatenate([tri, [[3, 3, 7]]])  # a degenerate face with a repeated vertex
    deltas = rng.normal(0, 0.05, (4, len(p), 3)) * (rng.uniform(size=(4, len(p), 1)) < 0.3)
    return p, tri, deltas


@pytest.mark.parametrize("weighting", ["area", "angle", "uniform"])
def test_sparse_scatter_adds_in_bincount_order(weighting: str) -> None:
    p, tri, _ = _mesh(0)
    contrib = normals._face_contributions(p, tri, weighting, per_face=False)
    scatter = normals.Scatter(tri, len(p), weighting)
    mine = scatter(normals._face_contributions(p, tri, weighting))
    assert np.array_equal(mine, normals._scatter(contrib, tri, len(p)))


@pytest.mark.parametrize("weld", [False, True])
@pytest.mark.parametrize("weighting", ["area", "angle"])
def test_shared_normal_deltas_equal_per_target_on_any_thread_count(weighting, weld) -> None:
    p, tri, deltas = _mesh(1)
    scheme = normals.NormalScheme(weighting, weld, 0.0, 0.0, True)
    per_target = [normals.normal_deltas(p, tri, d, scheme) for d in deltas]
    for workers in (1, 2):
        shared = normals.normal_deltas_shared(p, tri, deltas, scheme, workers=workers)
        for m, expected in enumerate(per_target):
            assert np.array_equal(shared[m], expected)


@pytest.mark.parametrize("weighting", ["area", "angle"])
def test_float32_normal_deltas_are_the_float64_ones_rounded(weighting) -> None:
    """float32 position deltas in, float32 normal deltas out (what the bake stores): the
    float64 path on the same (widened) values, rounded once."""
    p, tri, deltas = _mesh(2)
    scheme = normals.NormalScheme(weighting, True, 0.0, 0.0, True)
    d32 = deltas.astype(np.float32)
    wide = normals.normal_deltas_shared(p, tri, d32.astype(np.float64), scheme)
    narrow = normals.normal_deltas_shared(p, tri, d32, scheme, dtype=np.float32, workers=2)
    assert narrow.dtype == np.float32 and np.any(narrow != 0)
    assert np.array_equal(narrow, wide.astype(np.float32))


@pytest.mark.parametrize("weld", [False, True])
@pytest.mark.parametrize("weighting", ["area", "angle", "uniform"])
def test_normal_deltas_equal_the_row_layout_reference(weighting, weld) -> None:
    """The structure-of-arrays path (normal_area.Region: area, angle) against
    N(p + d) - N(p) computed with the (n, 3) row functions it replaced, whole mesh."""
    p, tri, deltas = _mesh(3)
    scheme = normals.NormalScheme(weighting, weld, 0.0, 0.0, True)
    group = normals.weld_groups(p) if weld else np.arange(len(p))
    n_ids = int(group.max()) + 1

    def unit(q):
        return normals.normalize(
            normals._scatter(
                normals._face_contributions(q, tri, weighting, per_face=False), group[tri], n_ids
            )
        )[group]

    shared = normals.normal_deltas_shared(p, tri, deltas, scheme, workers=2)
    for m, d in enumerate(deltas):
        expected = unit(p + d) - unit(p)
        expected[np.max(np.abs(expected), axis=1) < 1e-7] = 0.0
        assert np.any(shared[m] != 0)
        assert np.array_equal(shared[m], expected)


class _Mesh:  # what sculpt_seams reads of a mesh (weak-referenceable, unlike a namespace)
    def __init__(self, positions, joints, weights):
        self.positions, self.joints, self.weights = positions, joints, weights


class _Rig:
    def __init__(self, mesh):
        self.mesh = mesh

    @property
    def influences(self):
        return self.mesh.joints, self.mesh.weights


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_seam_averaging_over_seam_rows_equals_the_whole_mesh_average(dtype) -> None:
    """close_seams reads only vertices of seam groups with two or more members: the same
    result and note as averaging every group of the mesh (the code it replaced)."""
    from psdbake.bake.sculpts import seams as sculpt_seams

    rng = np.random.default_rng(7)
    p = rng.normal(0, 1, (400, 3))
    dup = rng.choice(400, 60, replace=False)  # seam copies: same position and skin
    positions = np.concatenate([p, p[dup], p[dup[:10]]])
    joints = rng.integers(0, 4, (400, 2))
    weights = rng.dirichlet([1, 1], 400)
    joints, weights = (
        np.concatenate([joints, joints[dup], joints[dup[:10]]]),
        np.concatenate([weights, weights[dup], weights[dup[:10]]]),
    )
    weights[-1] = [0.3, 0.7]  # a copy with other weights is not part of that seam
    rig = _Rig(_Mesh(positions, joints, weights))
    sculpt = (positions + rng.normal(0, 1e-2, positions.shape)).astype(dtype)
    first, group = sculpt_seams.seam_groups(rig)
    counts = np.bincount(group, minlength=len(first)).astype(np.float64)
    sums = [np.bincount(group, sculpt[:, k], len(first)) for k in range(3)]
    mean = np.stack(sums, axis=1) / counts[:, None]
    spread = np.linalg.norm(sculpt - mean[group], axis=1)
    out, notes = sculpt_seams.close_seams(sculpt, rig, 1e-3, "ex")
    assert np.array_equal(out, mean[group]) and out.dtype == np.float64
    assert notes and f"moves {int((spread > 1e-3).sum())} seam vertices" in notes[0]
    assert f"{2 * spread.max():.3g}" in notes[0]
    kept, none = sculpt_seams.close_seams(positions.astype(dtype), rig, 1e-3, "ex")
    assert kept.dtype == dtype and not none  # nothing moved apart: the sculpt as it is


def test_largest_moves_is_the_norm_maximum() -> None:
    c = np.random.default_rng(5).normal(0, 1, (6, 1001, 3))
    c[3] = 0.0
    expected = np.linalg.norm(c, axis=2).max(axis=1, initial=0.0)
    assert np.array_equal(_largest_moves(c, block=97), expected)


def test_mapped_sculpts_read_the_same_values(tmp_path: Path) -> None:
    data = np.random.default_rng(6).normal(0, 1, (50, 3)).astype(np.float32)
    np.save(tmp_path / "s.npy", data)
    mapped = map_positions(tmp_path / "s.npy", expected_vertices=50)
    assert isinstance(mapped, np.memmap) and mapped.dtype == np.float32
    assert np.array_equal(np.asarray(mapped, dtype=np.float64), read_positions(tmp_path / "s.npy"))
    np.save(tmp_path / "i.npy", np.ones((50, 3), dtype=np.int32))  # integers: converted
    assert map_positions(tmp_path / "i.npy").dtype == np.float64


@pytest.mark.parametrize(
    "content",
    [b"not a numpy file", None],  # unreadable; missing
)
def test_mapped_sculpt_errors_are_read_positions_errors(tmp_path: Path, content) -> None:
    path = tmp_path / "bad.npy"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(SculptError) as expected:
        read_positions(path, expected_vertices=3)
    with pytest.raises(SculptError) as got:
        map_positions(path, expected_vertices=3)
    assert got.value.message == expected.value.message


def test_mapped_sculpt_checks_count_and_finiteness(tmp_path: Path) -> None:
    data = np.zeros((4, 3), dtype=np.float32)
    data[2, 1] = np.nan
    np.save(tmp_path / "s.npy", data)
    with pytest.raises(SculptError, match="has 4 vertices, the mesh has 5"):
        map_positions(tmp_path / "s.npy", expected_vertices=5)
    with pytest.raises(SculptError, match="1 vertices are NaN or infinite"):
        map_positions(tmp_path / "s.npy", expected_vertices=4)


def test_streamed_glb_is_the_joined_glb(tmp_path: Path) -> None:
    for blob in (None, b"", b"abc", b"abcd" * 3 + b"x"):
        parts = glb_parts(b'{"asset":{"version":"2.0"}}', None if blob is None else [blob])
        assert b"".join(parts) == build_glb(b'{"asset":{"version":"2.0"}}', blob)
    doc = load(ROOT / "fixtures" / "elbow" / "elbow.glb")
    save(doc, tmp_path / "out.glb")
    assert (tmp_path / "out.glb").read_bytes() == to_glb_bytes(doc)
    save(doc, tmp_path / "out.gltf")
    again = load(tmp_path / "out.gltf")
    assert bytes(again.buffers[0]) == bytes(load(tmp_path / "out.glb").buffers[0])


def test_bake_bytes_do_not_depend_on_the_thread_count(tmp_path: Path, monkeypatch) -> None:
    outputs = []
    for threads in ("1", "2", "3"):
        monkeypatch.setenv("PSDBAKE_THREADS", threads)
        out = tmp_path / f"elbow_{threads}.glb"
        bake_file(ROOT / "fixtures/elbow/elbow.glb", ROOT / "fixtures/elbow/elbow.psd.yaml", out)
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1] == outputs[2]


def test_gltf_constants_are_pygltflibs() -> None:
    import pygltflib

    from psdbake.gltf import accessors

    for name in ("BYTE", "UNSIGNED_BYTE", "SHORT", "UNSIGNED_SHORT", "UNSIGNED_INT", "FLOAT"):
        assert getattr(accessors, name) == getattr(pygltflib, name)
    assert accessors.TARGETS == (pygltflib.ARRAY_BUFFER, pygltflib.ELEMENT_ARRAY_BUFFER)


@pytest.mark.slow
def test_version_and_inspect_import_no_heavy_library() -> None:
    """Startup stays light: ``psdbake --version`` loads none of scipy, pydantic, yaml,
    pygltflib, rich; ``psdbake inspect`` no scipy, YAML, pygltflib or bake pipeline (typer
    brings pydantic when it runs a command; tests/test_startup.py pins each command's
    imports in detail)."""
    import subprocess
    import sys

    probe = (
        "import sys, runpy; sys.argv = ['psdbake'] + sys.argv[1:]\n"
        "try:\n    runpy.run_module('psdbake', run_name='__main__')\n"
        "except SystemExit:\n    pass\n"
        "heavy = {'scipy', 'pydantic', 'yaml', 'pygltflib', 'rich', 'psdbake.bake.pipeline'}\n"
        "names = {m.split('.')[0] for m in sys.modules} | set(sys.modules)\n"
        "print(sorted(names & heavy), file=sys.stderr)\n"
    )
    for args, allowed in (
        (["--version"], set()),
        (["inspect", str(ROOT / "fixtures/elbow/elbow.glb")], {"rich", "pydantic"}),
    ):
        run = subprocess.run(
            [sys.executable, "-c", probe, *args], capture_output=True, text=True, check=True
        )
        loaded = set(eval(run.stderr.strip().splitlines()[-1]))  # a printed list of names
        assert loaded <= allowed, (args, loaded)
