"""The rest share's joint-weighted metric (issue 26, ``psd.falloff.rest_metric_weights``).

- the rule: each control's share of the sculpted correctives through the skin weights,
  normalized to the largest, floored;
- exactness: rho = 1 (so s_rest = 1 and the cardinal weights stay 0/1) at every example
  under any weights > 0 (hypothesis, derandomized in CI);
- the RBF is untouched: only the rest share changes; unit weights are the plain metric;
- the metadata field round-trips, an old block without it reads as before, a bad one is
  refused with one message (and by the installed ``pose --drive``: one line, exit 2).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT
from hypothesis import given
from hypothesis import strategies as st

from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.errors import InputError, SolveError
from psdbake.psd.falloff import (
    REST_METRIC_FLOOR,
    Falloff,
    check_rest_metric,
    rest_metric_for,
    rest_metric_weights,
    rest_share_fade,
    weighted_distances,
)
from psdbake.psd.pose_space import Control, PoseSpace
from psdbake.psd.solve import build, solve

BIN = Path(sys.executable).parent


def _space(c: int) -> PoseSpace:
    return PoseSpace([Control(f"j{i}", kind="rotation") for i in range(c)])


def _rotvecs(rng: np.random.Generator, n: int, c: int, moved: int) -> np.ndarray:
    """(n, 3c) rotvec features, each example moving ``moved`` of the c controls."""
    f = np.zeros((n, 3 * c))
    for k in range(n):
        for j in rng.choice(c, size=moved, replace=False):
            f[k, 3 * j : 3 * j + 3] = rng.normal(0.0, 0.6, 3)
    return f


def test_weights_are_each_controls_share_of_the_correctives_floored() -> None:
    d = np.zeros((3, 4, 3))  # rest row zeros, two examples, 4 vertices
    d[1, 0] = [3.0, 4.0, 0.0]  # |d| 5 on vertex 0
    d[2, 1] = [0.0, 0.0, 2.0]  # |d| 2 on vertex 1
    w = np.array([[1.0, 0.0, 0.0], [0.5, 0.5, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    a = rest_metric_weights(d, w)
    # m = (5 * 1 + 2 * 0.5, 2 * 0.5, 0) = (6, 1, 0)
    np.testing.assert_allclose(a, [1.0, 1.0 / 6.0, REST_METRIC_FLOOR], rtol=1e-15)
    np.testing.assert_array_equal(rest_metric_weights(np.zeros_like(d), w), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(rest_metric_weights(d, w, floor=0.5), [1.0, 0.5, 0.5])
    # who measures in it: PSD's Gaussian only (WPSD and the other kernels: the RBF's metric)
    np.testing.assert_array_equal(
        rest_metric_for("psd", "gaussian", d, w), rest_metric_weights(d, w)
    )
    assert rest_metric_for("wpsd", "gaussian", d, w) is None
    assert rest_metric_for("psd", "wendland", d, w) is None


@given(
    seed=st.integers(0, 2**32 - 1),
    c=st.integers(1, 6),
    n=st.integers(1, 7),
)
def test_rho_is_one_at_every_example_under_any_weights(seed: int, c: int, n: int):
    rng = np.random.default_rng(seed)
    space = _space(c)
    f = _rotvecs(rng, n, c, moved=int(rng.integers(1, c + 1)))
    a = rng.uniform(1e-6, 1.0, c)  # any weights > 0, tiny ones included (the floor off)
    a[int(rng.integers(c))] = 1.0
    try:
        system = build(f, [f"e{k}" for k in range(n)], space=space, kernel="gaussian",
                       falloff="auto", rest_metric=a, ridge=0.0)  # fmt: skip
        solver = solve(system, warn=False)
    except SolveError:  # ill-conditioned draws: not this property
        return
    x = solver.features
    sq = space.control_sq_distances(x, x)
    rest = np.zeros(sq.shape[:2], dtype=bool)
    rest[:, 0] = True
    assert system.falloff is not None and system.falloff.rest_share is not None
    fade = rest_share_fade(weighted_distances(sq, a), rest, *system.falloff.rest_share)
    np.testing.assert_array_equal(fade[1:], 1.0)  # every sculpted example: exactly 1
    c_at = solver.evaluate(x)
    raw = solver.evaluate(x, raw=True)
    np.testing.assert_array_equal(c_at[1:], raw[1:])  # coverage exactly 1 there
    if solver.condition < 1e8:  # exact interpolation holds to ~ cond * 1e-16
        np.testing.assert_allclose(c_at[1:], np.eye(n + 1)[1:], rtol=0, atol=1e-7)


def test_the_metric_changes_only_the_rest_share_and_unit_weights_are_the_plain_metric():
    import dataclasses

    rng = np.random.default_rng(7)
    c, n = 6, 8
    space = _space(c)
    f = _rotvecs(rng, n, c, moved=2)
    names = [f"e{k}" for k in range(n)]
    opts = dict(space=space, kernel="gaussian", falloff="auto", ridge=1e-8)
    ones = solve(build(f, names, rest_metric=np.ones(c), **opts), warn=False)
    assert ones.falloff is not None
    plain = dataclasses.replace(ones, falloff=dataclasses.replace(ones.falloff, rest_metric=None))
    a = np.array([1.0, 0.05, 0.05, 0.3, 0.05, 0.05])
    weighted = solve(build(f, names, rest_metric=a, **opts), warn=False)
    q = 0.4 * rng.normal(size=(200, 3 * c))
    np.testing.assert_array_equal(weighted.evaluate(q, raw=True), plain.evaluate(q, raw=True))
    np.testing.assert_allclose(ones.evaluate(q), plain.evaluate(q), rtol=0, atol=1e-12)
    cov_w = weighted.evaluate(q) / weighted.evaluate(q, raw=True)
    cov_p = plain.evaluate(q) / plain.evaluate(q, raw=True)
    assert np.nanmax(np.abs(cov_w - cov_p)) > 0.1  # it does act


def test_the_weighted_share_goes_with_the_weights_only() -> None:
    """PSD's Gaussian fades over REST_METRIC_SHARE in the weighted metric, over
    KERNEL_FALLOFF's share without it (a WPSD bake's PSD fallback: its bytes unchanged)."""
    from psdbake.psd.falloff import KERNEL_FALLOFF, REST_METRIC_SHARE

    space = _space(3)
    f = _rotvecs(np.random.default_rng(3), 5, 3, moved=2)
    names = [f"e{k}" for k in range(5)]
    plain = build(f, names, space=space, kernel="gaussian", falloff="auto")
    weighted = build(
        f, names, space=space, kernel="gaussian", falloff="auto", rest_metric=[1, 0.5, 0.05]
    )
    assert plain.falloff is not None and weighted.falloff is not None
    assert plain.falloff.rest_share[:2] == KERNEL_FALLOFF[("psd", "gaussian")][1]
    assert weighted.falloff.rest_share[:2] == REST_METRIC_SHARE[("psd", "gaussian")]
    assert plain.falloff.rest_metric is None
    np.testing.assert_array_equal(weighted.falloff.rest_metric, [1, 0.5, 0.05])


def test_metadata_round_trip_old_blocks_and_bad_fields() -> None:
    fade = Falloff(np.array([-np.inf, 1.0]), np.array([1.0, 1.0]), (0.45, 0.6, 32.0),
                   np.array([1.0, 0.05]))  # fmt: skip
    block = fade.describe()
    assert block["rest_metric"] == [1.0, 0.05]
    again = Falloff.from_block(block, controls=2)
    assert again is not None and again.rest_metric is not None
    np.testing.assert_array_equal(again.rest_metric, [1.0, 0.05])
    old = {k: v for k, v in block.items() if k != "rest_metric"}
    before = Falloff.from_block(old, controls=2)
    assert before is not None and before.rest_metric is None
    for bad, message in [
        ([1.0], "drivers.falloff.rest_metric has 1 weights for 2 controls"),
        ([1.0, -0.5], "drivers.falloff.rest_metric must be finite weights > 0"),
        ([0.0, 0.0], "drivers.falloff.rest_metric must be finite weights > 0"),
        ([1.0, 0.0], "drivers.falloff.rest_metric must be finite weights > 0"),
        ([1.0, "x"], "drivers.falloff.rest_metric must hold numbers only"),
        ("1, 1", "drivers.falloff.rest_metric must be a non-empty list of numbers"),
    ]:
        with pytest.raises(InputError, match="^" + message.replace(".", r"\.")):
            Falloff.from_block({**block, "rest_metric": bad}, controls=2)
    with pytest.raises(InputError, match="must be finite"):
        check_rest_metric([float("nan"), 1.0])


def test_a_files_weights_are_read_divided_by_the_largest() -> None:
    """rho is homogeneous of degree 0 in the weights: a file's [2^1020, 2^1016] plays as
    [1, 1/16] (a hand-edited [1e308, 1e308] once gave NaN positions at exit 0), and
    psdbake's own weights, largest 1, read back bit for bit."""
    np.testing.assert_array_equal(check_rest_metric([2.0**1020, 2.0**1016]), [1.0, 0.0625])
    assert np.all(np.isfinite(check_rest_metric([1e308, 1e308])))
    np.testing.assert_array_equal(check_rest_metric([0.05, 1.0, 0.3]), [0.05, 1.0, 0.3])


def _gaussian_elbow(tmp_path: Path) -> Path:
    """fixtures/elbow baked by the installed command with PSD's Gaussian (its spec names
    wendland; the sculpts by absolute path)."""
    folder = ROOT / "fixtures/elbow"
    text = (folder / "elbow.psd.yaml").read_text().replace("kernel: wendland", "kernel: gaussian")
    text = text.replace("sculpt: sculpts/", f"sculpt: {folder}/sculpts/")
    spec = tmp_path / "elbow.gaussian.yaml"
    spec.write_text(text)
    out = tmp_path / "elbow.glb"
    run = subprocess.run(
        [str(BIN / "psdbake"), "bake", str(folder / "elbow.glb"), str(spec), "-o", str(out),
         "--quiet"], capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    return out


@pytest.mark.slow
def test_installed_pose_drive_refuses_a_bad_rest_metric(tmp_path: Path) -> None:
    from psdbake.gltf.document import load, save

    baked = _gaussian_elbow(tmp_path)
    doc = load(baked)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    falloff = block["drivers"]["falloff"]
    assert falloff["rest_metric"] == [1.0]  # one control: its whole share
    evaluator = DriverEvaluator.from_block(block["drivers"])
    assert evaluator.falloff is not None and evaluator.falloff.rest_metric is not None
    falloff["rest_metric"] = [1.0, 2.0]
    bad = tmp_path / "bad.glb"
    save(doc, bad)
    run = subprocess.run(
        [str(BIN / "psdbake"), "pose", str(bad), "--drive", "-o", str(tmp_path / "p.npy")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines() == [
        f"psdbake: {bad}: drivers.falloff.rest_metric has 2 weights for 1 controls"
    ]
    assert json.loads(json.dumps(falloff))  # the block stays plain JSON


@pytest.mark.node
@pytest.mark.samples
def test_interactivity_graph_plays_the_weighted_rest_share(node_tools: Path, tmp_path: Path):
    """Fox's live bake (four leg controls, PSD Gaussian): at its test vectors' poses, one of
    which the rest metric moves by more than 0.1 in a cardinal weight, the
    KHR_interactivity graph (Babylon.js) sets the weights the reference gives."""
    import copy
    import dataclasses

    from conftest import require_samples
    from live_rigs import RIGS, bake_live_rig
    from test_live_graph import _error, run_graph

    from psdbake.gltf.document import load

    require_samples()
    rig = dataclasses.replace(
        RIGS["Fox"], solver=[*RIGS["Fox"].solver, "output: {live: interactivity}"]
    )
    glb = bake_live_rig(rig, tmp_path / "Fox")
    doc = load(glb)
    (block,) = [
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    ]
    d = block["drivers"]
    assert len(set(d["falloff"]["rest_metric"])) > 1  # not the plain metric
    plain = copy.deepcopy(d)
    del plain["falloff"]["rest_metric"]
    ev, ev_plain = DriverEvaluator.from_block(d), DriverEvaluator.from_block(plain)
    jobs, moved = [], 0.0
    for v in d["test_vectors"]:
        inputs = [np.asarray(x, dtype=float).reshape(1, -1) for x in v["inputs"]]
        values = ev.values_from_inputs(inputs)
        moved = max(moved, float(np.abs(ev.cardinal(values) - ev_plain.cardinal(values)).max()))
        locals_ = {}
        for c, x in zip(d["controls"], v["inputs"], strict=True):
            t = doc.json["nodes"][c["node"]].get("translation", [0.0, 0.0, 0.0])
            locals_[str(c["node"])] = [*x, *t]
        jobs.append({"locals": locals_})
    assert moved > 0.1, moved
    out = run_graph(node_tools, glb, jobs, tmp_path)
    errors = [_error(j) for j in out["jobs"]]
    assert max(errors) <= 1e-9, errors
