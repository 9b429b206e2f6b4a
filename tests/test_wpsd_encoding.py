"""WPSD encoding on the random-pose chain rig (fixtures/chain.py), baked with the defaults.

The case is the issue-10 chain at 1,250 vertices and 4 s clips (same 32 random examples,
same kernel default), so one in-process bake serves every test here. Checked on the file
as written (read back, not from the bake's memory):
- it bakes with the defaults, within the default tolerance, with at most max_targets;
- the reported per-clip max and RMS errors match an independent measurement: exact WPSD
  (its own solver over every vertex) against the file's targets driven by its weights
  channels, sampled at the clips' keyframe times;
- three.js, playing the examples' poses with the live-evaluated weights, reproduces the
  sculpts to within 0.02x the LBS error;
- an explicit tolerance out of reach fails fast; ``auto`` with a tiny budget bakes and warns.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import given, settings
from hypothesis import strategies as st

from psdbake.app.inspect import summarize
from psdbake.bake import pipeline as P
from psdbake.bake.encode import lowrank
from psdbake.bake.spec.loader import load_spec
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.errors import BakeFailed
from psdbake.gltf.document import load, save
from psdbake.gltf.encoding import add_accessor
from psdbake.psd import wpsd
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.mesh import read_mesh

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.chain import BONES, ChainCase, example_rotations, write_case  # noqa: E402

CASE = ChainCase(vertices=1_250, clip_seconds=4.0)


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> dict:
    folder = tmp_path_factory.mktemp("chain")
    paths = write_case(folder, CASE, kernel="wendland")
    # wendland spelled out (the WPSD default until issue 26): the independent reference
    # below leaves out the posed bound, which wendland never reaches on this chain
    out = folder / "baked.glb"
    report = P.bake_file(paths["glb"], paths["wpsd"], out)
    return {**paths, "out": out, "report": report, "folder": folder}


def test_chain_bakes_wpsd_with_wendland(chain: dict) -> None:
    report = chain["report"]
    assert report.method == "wpsd" and report.kernel == "wendland"
    assert 0 < report.targets_added <= 64  # output.max_targets default
    assert report.max_bake_error <= report.tolerance
    assert report.encoding_bound <= report.encoding_error <= report.tolerance
    assert report.wpsd_encoding in ("svd", "weighted_svd")
    assert not [w for w in report.warnings if "from exact" in w]
    block = load(chain["out"]).json["meshes"][0]["extras"]["psdbake"]
    assert block["wpsd_encoding"] == report.wpsd_encoding
    assert summarize(load(chain["out"])).meshes[0].psdbake["wpsd_encoding"] == (
        report.wpsd_encoding
    )
    clips = report.to_json()["clips"]
    assert [c["name"] for c in clips] == ["Sway", "Coil"]
    assert all(0 < c["rms_error"] < c["max_error"] for c in clips)


def _exact_and_baked(chain: dict) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Per clip: (name, exact WPSD deltas, baked deltas, support) at the clip's keys."""
    prep = P.prepare(load(chain["glb"]), load_spec(chain["wpsd"]))
    corr = P._solver_correctives(prep.solver, prep.examples, prep.rig.mesh.vertex_count)
    s = prep.spec.solver
    rest = prep.solver.rest_index is not None
    # The spec's solver fields spelled out here, not through SolverSpec.wpsd_options: the
    # reference stays independent of the mapping the bake uses.
    solver = wpsd.solve(
        wpsd.build(
            prep.solver.features[int(rest) :],
            list(prep.solver.names[int(rest) :]),
            prep.binding.skin_weights(prep.rig),
            space=prep.binding.space,
            kernel=s.kernel,
            sigma=None if s.sigma == "auto" else float(s.sigma),
            # what leave-one-out chose (null with an explicit sigma, then unused)
            sigma_scale=chain["report"].sigma_scale or wpsd.AUTO_SIGMA_SCALE,
            degree=s.polynomial,
            ridge=s.regularization,
            include_rest=s.rest_example,
            clamp=s.clamp,
            normalize=s.normalize_mode(),
            falloff=s.falloff,
        )
    )
    support = np.flatnonzero(np.any(corr != 0, axis=(0, 2)))
    doc = load(chain["out"])
    mesh = read_mesh(doc, 0)
    targets = np.stack([t["POSITION"] for t in mesh.targets])  # (M, V, 3) from the file
    skeleton = prep.rig.skeleton
    out = []
    for clip in read_clips(doc):
        times = np.unique(np.concatenate([c.input for c in clip.channels if c.path != "weights"]))
        pose = sample_clip(skeleton, clip, times)
        exact = solver.evaluate_deltas(prep.binding.features(prep.rig, pose), corr)
        weights = pose.weights[mesh.nodes[0]]
        baked = np.einsum("tm,mvi->tvi", weights, targets)
        out.append((clip.name, exact, baked, support))
    return out


def test_reported_errors_match_an_independent_measurement(chain: dict) -> None:
    reported = {c.name: c for c in chain["report"].clips}
    for name, exact, baked, support in _exact_and_baked(chain):
        err = np.linalg.norm(exact - baked, axis=2)
        mx = float(err.max())
        rms = float(np.sqrt((err[:, support] ** 2).mean()))
        r = reported[name]
        # the report covers every bake sample (the keys plus refinements between them), so
        # its max can only be larger; the keys hold the worst frames (measured: equal)
        assert mx <= r.max_error * (1 + 1e-3) + 1e-9, (name, mx, r.max_error)
        assert mx >= 0.9 * r.max_error, (name, mx, r.max_error)
        assert abs(rms - r.rms_error) <= 0.05 * r.rms_error, (name, rms, r.rms_error)


def _with_example_clip(chain: dict) -> tuple[Path, np.ndarray]:
    """The baked file plus a clip 'Examples' (key k = example k, live-evaluated weights)."""
    doc = load(chain["out"])
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    live = DriverEvaluator.from_block(block["drivers"])
    quats = example_rotations(CASE)  # (N, 3, 4)
    weights = live.weights_from_locals(
        rotations={b: quats[:, j] for j, b in enumerate(BONES)}
    )  # (N, M)
    times = np.arange(len(quats), dtype=np.float64)
    t_acc = add_accessor(doc, times.astype(np.float32), accessor_type="SCALAR", min_max=True)
    nodes = {n["name"]: i for i, n in enumerate(doc.json["nodes"])}
    samplers, channels = [], []
    for j, bone in enumerate(BONES):
        samplers.append({"input": t_acc, "output": add_accessor(doc, quats[:, j])})
        channels.append({"sampler": j, "target": {"node": nodes[bone], "path": "rotation"}})
    samplers.append({"input": t_acc, "output": add_accessor(doc, weights.reshape(-1))})
    channels.append({"sampler": len(BONES), "target": {"node": nodes["Chain"], "path": "weights"}})
    doc.json["animations"].append({"name": "Examples", "samplers": samplers, "channels": channels})
    path = chain["folder"] / "examples.glb"
    save(doc, path)
    return path, times


def test_three_reproduces_the_examples(chain: dict, node_tools: Path) -> None:
    from test_rig_three import _run_three

    from fixtures.truth import lbs_pose
    from fixtures.truth import load_rig as load_truth_rig

    path, times = _with_example_clip(chain)
    clip = len(load(path).json["animations"]) - 1
    three = _run_three(node_tools, path, [{"clip": clip, "times": times.tolist()}])
    rig = load_truth_rig(chain["glb"])
    ratios = []
    for k, frame in enumerate(three["frames"]):
        played = np.asarray(frame["positions"][0]).reshape(-1, 3)
        sculpt = np.load(chain["folder"] / "sculpts" / f"ex_{k:02d}.npy").astype(np.float64)
        pose = rig.skeleton.rest_pose()
        for j, bone in enumerate(BONES):
            pose = pose.with_rotation(rig.skeleton.names.index(bone), example_rotations(CASE)[k, j])
        lbs = float(np.linalg.norm(lbs_pose(rig, pose) - sculpt, axis=1).max())
        ratios.append(float(np.linalg.norm(played - sculpt, axis=1).max()) / lbs)
    print(f"three.js examples: max error / LBS error, worst {max(ratios):.3g}")
    assert max(ratios) <= 0.02


def _variant(chain: dict, output: str, name: str) -> Path:
    spec = chain["wpsd"].read_text() + "output:\n" + output
    path = chain["folder"] / name
    path.write_text(spec)
    return path


def test_explicit_tolerance_out_of_reach_fails_fast(chain: dict) -> None:
    spec = _variant(chain, "  tolerance: 1.0e-4\n  max_targets: 8\n", "strict.yaml")
    out = chain["folder"] / "strict.glb"
    with pytest.raises(BakeFailed) as info:
        P.bake_file(chain["glb"], spec, out)
    msg = str(info.value)
    assert "at most 8 targets" in msg and "spectrum bound" in msg, msg
    assert "needs between" in msg and "output.max_targets" in msg, msg
    assert not out.exists()


def test_auto_within_a_small_budget_bakes_and_warns(chain: dict) -> None:
    spec = _variant(chain, "  max_targets: 4\n", "small.yaml")
    report = P.bake_file(chain["glb"], spec, chain["folder"] / "small.glb")
    assert report.targets_added == 4
    assert report.max_bake_error > report.tolerance
    assert report.encoding_bound <= report.encoding_error
    assert [w for w in report.warnings if f"over the tolerance ({report.tolerance:.3g}, auto)" in w]
    data = json.loads(json.dumps(report.to_json()))
    assert data["totals"]["max_bake_error"] == max(c["max_error"] for c in data["clips"])


class _Field:
    """An exact field as the encoder iterates it: (columns, block (F, 3S)) chunks."""

    def __init__(self, a: np.ndarray) -> None:
        self.a, self.support = a, np.arange(a.shape[1] // 3)

    def __iter__(self):  # type: ignore[no-untyped-def]
        yield slice(0, self.a.shape[1]), self.a


def test_over_the_budget_the_weighted_svd_runs_once_at_the_cap(monkeypatch) -> None:
    """When neither encoding meets the aim at max_targets, the encoder takes the weighted
    SVD at the cap without bisecting below it (where every probe is over the aim too): a
    smooth rank-5 field plus 10 vertices of per-frame noise, whose RMS lower bound is far
    below the max error any rank under 30 leaves."""
    from psdbake.bake.encode import lowrank
    from psdbake.bake.encode import wpsd as encode_wpsd

    rng = np.random.default_rng(7)
    f, s = 60, 2000
    a = 0.01 * rng.normal(size=(f, 5)) @ rng.normal(size=(5, 3 * s))
    a[:, :30] += rng.normal(size=(f, 30))
    ranks: list[int] = []
    original = lowrank.weighted_svd

    def counting(blocks, spec, coeffs, rank):  # type: ignore[no-untyped-def]
        ranks.append(rank)
        return original(blocks, spec, coeffs, rank)

    monkeypatch.setattr(lowrank, "weighted_svd", counting)
    basis = encode_wpsd.choose_basis(_Field(a), f, 0.1, strict=False, max_targets=20)
    assert basis.errors.max > encode_wpsd.BASIS_SHARE * 0.1  # over the aim at the budget
    assert ranks == [20] and basis.weights.shape[1] == 20


@settings(max_examples=25, deadline=None)
@given(st.integers(4, 30), st.integers(10, 40), st.integers(1, 6), st.integers(0, 2**31 - 1))
def test_spectrum_bounds_hold(frames: int, vertices: int, rank: int, seed: int) -> None:
    """lower bound <= weighted SVD <= SVD <= upper bound, on random near-low-rank fields."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(frames, 5)) @ rng.normal(size=(5, 3 * vertices))
    a += 0.05 * rng.normal(size=a.shape)
    blocks = [(slice(0, a.shape[1]), a)]
    spec = lowrank.spectrum(blocks, frames, vertices)
    rank = min(rank, frames)
    coeffs = lowrank.coefficients(blocks, spec.vectors[:, : min(frames, rank + 4)], a.shape[1])
    svd = lowrank.measure(blocks, spec.vectors[:, :rank], coeffs[:rank], vertices).max
    weighted = lowrank.weighted_svd(blocks, spec, coeffs, rank)[2].max
    slack = 1e-5 * float(np.abs(a).max())  # float32 products
    assert spec.lower_bound(rank) <= weighted + slack
    assert weighted <= svd + slack
    assert svd <= spec.upper_bound(rank) + slack


@pytest.mark.slow
def test_cli_budget_promises(chain: dict) -> None:
    """Through the installed command: an explicit tolerance out of reach exits 1 with one
    line and writes nothing; auto within a small budget exits 0, warns, and its --json
    names the encoding and each clip's max and RMS error."""
    import subprocess

    exe = Path(sys.executable).parent / "psdbake"
    strict = _variant(chain, "  tolerance: 1.0e-4\n  max_targets: 8\n", "cli_strict.yaml")
    out = chain["folder"] / "cli_strict.glb"
    run = subprocess.run(
        [str(exe), "bake", str(chain["glb"]), str(strict), "-o", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 1, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs between" in lines[0] and "Traceback" not in run.stderr
    assert not out.exists()
    small = _variant(chain, "  max_targets: 4\n", "cli_small.yaml")
    run = subprocess.run(
        [str(exe), "bake", str(chain["glb"]), str(small), "-o", str(out), "--json", "-q"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["wpsd_encoding"] in ("svd", "weighted_svd")
    assert data["totals"]["targets_added"] == 4
    assert all(0 < c["rms_error"] < c["max_error"] for c in data["clips"])
    # --quiet silences the warning line on stderr; --json keeps it.
    assert run.stderr == ""
    assert any(f"over the tolerance ({data['tolerance']:.3g}, auto)" in w for w in data["warnings"])
