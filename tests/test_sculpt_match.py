"""Sculpts made before a tool welded or split the mesh, matched by posed position
(psdbake.bake.sculpts.match): a synthetic weld/split with known answer, the refusal when
the match is ambiguous, and Fox after the real ``gltf-transform optimize`` (tests/node)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import NODE_DIR, ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from psdbake.bake.sculpts.match import AMBIGUOUS, match_by_position
from psdbake.rig.clips import sample_clip
from psdbake.rig.skeleton import NodePose

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import load_rig as load_truth_rig  # noqa: E402
from fixtures.truth import truth_pose  # noqa: E402


def _case(seed: int, points: int, copies: int, corrective: float):
    """Distinct points (grid spacing 1) with 1..copies copies each in a shuffled original
    order; a sculpt of the original (posed = the points moved rigidly, plus a corrective
    of size ``corrective``, copies alike); a welded / split mesh of the same points in
    another order. Returns (sculpt, posed mesh, first, group, the right answer)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(points ** (1 / 3)))
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    base = grid[rng.permutation(len(grid))[:points]].astype(np.float64)
    posed = base @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T + [3.0, 0.5, -2.0]
    fix = corrective * rng.uniform(-1, 1, size=base.shape) / np.sqrt(3)
    original = rng.permutation(np.repeat(np.arange(points), rng.integers(1, copies + 1, points)))
    sculpt = (posed + fix)[original]
    mesh = rng.permutation(np.repeat(np.arange(points), rng.integers(1, copies + 1, points)))
    first = np.array([np.flatnonzero(mesh == p)[0] for p in range(points)])
    order = np.argsort(first)  # groups numbered by first occurrence, as sculpt_seams does
    group = np.argsort(order)[mesh]
    return sculpt, posed[mesh], first[order], group, (posed + fix)[mesh]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), copies=st.integers(1, 4), size=st.floats(0.0, 0.3))
def test_a_welded_or_split_mesh_gets_each_sculpt_vertex(seed: int, copies: int, size: float):
    """Correctives under a third of the vertex spacing: the match is the right one."""
    sculpt, posed, first, group, want = _case(seed, 300, copies, size)
    match = match_by_position(sculpt, posed, first, group)
    assert match.ambiguous == 0
    np.testing.assert_array_equal(match.positions, want)


def test_a_match_as_unclear_as_the_spacing_is_refused() -> None:
    """Correctives as large as the spacing (1): nearness no longer says which vertex."""
    sculpt, posed, first, group, _ = _case(7, 300, 2, 3.0)
    assert match_by_position(sculpt, posed, first, group).ambiguous > 0
    assert AMBIGUOUS > 1


GLTF_TRANSFORM = NODE_DIR / "node_modules" / ".bin" / "gltf-transform"


@pytest.mark.slow
def test_rebake_after_gltf_transform_optimize(
    tmp_path: Path, samples_dir: Path, node_tools: Path
) -> None:
    """Fox welded by ``gltf-transform optimize`` (no simplify, no compression: 1,728 ->
    434 vertices) re-bakes with the sculpts made on the original: each matched sculpt is
    the DQS truth computed on the welded mesh itself (to float32), and the bake holds."""
    src = samples_dir / "Fox/glTF-Binary/Fox.glb"
    welded = tmp_path / "fox_optimized.glb"
    cmd = [str(GLTF_TRANSFORM), "optimize", str(src), str(welded)]
    cmd += ["--texture-compress", "false", "--simplify", "false", "--compress", "false"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    rig, after = load_truth_rig(src), load_truth_rig(welded)
    assert (rig.mesh.vertex_count, after.mesh.vertex_count) == (1728, 434)
    clips = {c.name: c for c in rig.clips}
    lines = ["psdbake: 1", "mesh: 0", "controls: all", "examples:"]
    truths = {}
    for name, key in [("Walk", 4), ("Walk", 12), ("Run", 6), ("Run", 15)]:
        t = float(clips[name].keyframe_times()[key])
        pose = sample_clip(rig.skeleton, clips[name], np.array([t]))
        np.save(tmp_path / f"{name}{key}.npy", truth_pose(rig, pose).astype(np.float32))
        # the original pose on the welded skeleton (optimize also resamples the clips)
        by_name = [rig.skeleton.names.index(n) for n in after.skeleton.names]
        moved = NodePose(
            pose.translation[:, by_name], pose.rotation[:, by_name], pose.scale[:, by_name]
        )
        truths[f"{name}{key}"] = truth_pose(after, moved)
        lines += [f"  - name: {name}{key}", f"    pose: {{animation: {name}, time: {t!r}}}"]
        lines += [f"    sculpt: {name}{key}.npy"]
    spec = tmp_path / "spec.yaml"
    spec.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.glb"
    psdbake = ROOT / ".venv" / "bin" / "psdbake"
    proc = subprocess.run(
        [str(psdbake), "bake", str(welded), str(spec), "-o", str(out), "--report",
         str(tmp_path / "r.json")],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.count("matched by posed position") == 4
    from psdbake.bake.pipeline import prepare  # the matched sculpts themselves
    from psdbake.bake.spec.loader import load_spec
    from psdbake.gltf.document import load

    prep = prepare(load(welded), load_spec(spec))
    from scipy.spatial import cKDTree

    # a wrong match is off by a vertex spacing (0.73 model units at the least)
    distinct = np.unique(after.mesh.positions, axis=0)
    spacing = float(cKDTree(distinct).query(distinct, k=2)[0][:, 1].min())
    for e in prep.examples:
        assert e.sculpt is not None
        err = float(np.linalg.norm(np.asarray(e.sculpt) - truths[e.name], axis=1).max())
        print(
            f"{e.name}: matched sculpt vs DQS on the welded mesh {err:.3g} (spacing {spacing:.3g})"
        )
        assert err <= 1e-7 * after.bbox_diagonal(), (e.name, err)  # float32 sculpts
