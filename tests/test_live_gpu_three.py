"""psdbake's exact WPSD on the GPU: three.js in headless Chromium (SwiftShader, a CPU
renderer) with runtime/js/three.js ``attachGpu`` (``output.live: gpu``).

The page (tests/node/three_gpu.html) poses the model, runs the adapter's update and
reads back what the vertex stage computed (each vertex drawn as a point into a float
render target: the skinned world position, then the world normal). Held against
psdbake's exact WPSD from Python at the page's pose (tests/live_gpu.py: the bake's WPSD
system, its posed bound, LBS), at random poses and cross-faded clips, on the elbow
fixture (its wendland spec, and the Gaussian with poses between its examples), the 10k
chain rig, Fox and the candy-wrapper forearm (tests/test_wpsd_forearm.py's rig): within
GOAL of the mesh's diagonal (issue 25). On the Gaussian rigs the bound's limit is looser
between the examples (issue 26): the same GPU positions are more than 10 GOAL from the
field with the plain limit b_i (measured: Gaussian elbow 8.7e-3, chain 9.3e-4, Fox
2.7e-4, forearm 1.9e-2 of the diagonal), so a shader with the plain bound fails; and deep
between them the limit follows the examples' posed lengths (issue 26's forearm): more than
10 GOAL from the looser limit alone (Gaussian elbow 2.4e-2, Fox 7.2e-4, forearm 2.5e-2;
the chain's poses do not reach it, 1.7e-7), so a shader without the lengths fails.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from browser import Browser, serve_three
from conftest import ROOT, require_samples
from live_gpu import Reference, write_forearm
from live_rigs import FOX, LiveRig, bake_live_rig
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.gpu import read_gpu, read_gpu_lengths, read_gpu_normals
from psdbake.bake.write.live import control_inputs
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.gltf.document import load
from psdbake.psd.bound import bound_scale
from psdbake.psd.wpsd.live import apply_rows, row_weights, vertex_limits

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.chain import write_case  # noqa: E402

#: |GPU - exact| / bbox diagonal: 10x under issue 25's goal (1e-5); measured 5.9e-8 (Fox) to
#: 1.7e-7 (chain) in SwiftShader's float32, so 6x headroom
GOAL = 1e-6
#: the GPU's world normals vs the exact correctives' linearized normals: degrees
NORMAL_DEG = 0.05

FOX_WPSD = LiveRig(
    "Fox",
    FOX.source,
    FOX.controls,
    FOX.clip_examples,
    [],
    ["solver: {method: wpsd}", "output: {live: gpu, lost_correctives: warn}"],
)
#: pages whose bound is active between the examples (Gaussian rows): the plain b_i in the
#: shader would fail them
BETWEEN_PAGES = ("gaussian", "chain", "Fox", "forearm")
#: pages where the limit deep between the examples follows their posed lengths and is
#: active there: the looser limit alone in the shader would fail them
LENGTH_PAGES = ("gaussian", "forearm", "Fox")
CROSSFADES = {
    "elbow": [("Flex", "Flex", t, 0.4) for t in (0.3, 1.1, 2.0)],
    "gaussian": [("Flex", "Flex", t, 0.4) for t in (0.3, 1.1, 2.0)],
    "chain": [("Sway", "Coil", t, 0.0) for t in (0.4, 1.3, 2.2)],
    "Fox": [("Walk", "Run", t, 0.0) for t in (0.2, 0.45, 0.6)],
    "forearm": [("Quality", "Quality", t, 0.5) for t in (0.3, 0.9, 1.4)],
}


def _with_live(spec: Path, out: Path) -> Path:
    text = spec.read_text()
    text = (
        text.replace("output:\n", "output:\n  live: gpu\n", 1)
        if "output:\n" in text
        else text + "output:\n  live: gpu\n"
    )
    out.write_text(text)
    return out


def _bake(name: str, root: Path) -> tuple[Path, Reference]:
    folder = root / name
    if name in ("elbow", "gaussian"):
        shutil.copytree(ROOT / "fixtures/elbow", folder)
        wpsd_spec = folder / "elbow.wpsd.yaml"
        if name == "gaussian":  # issue 26's bound between the examples: Gaussian rows
            text = wpsd_spec.read_text().replace("kernel: wendland", "kernel: gaussian")
            wpsd_spec = folder / "gaussian.wpsd.yaml"
            wpsd_spec.write_text(text)
        source, spec = folder / "elbow.glb", _with_live(wpsd_spec, folder / "g.yaml")
    elif name == "forearm":  # issue 26's forearm: the limit follows the posed lengths
        source, spec = write_forearm(folder)
    elif name == "chain":
        write_case(folder)
        source, spec = folder / "chain.glb", _with_live(folder / "wpsd.yaml", folder / "g.yaml")
    else:
        require_samples()
        out = bake_live_rig(FOX_WPSD, folder)
        return out, Reference.of(FOX.source, folder / "spec.yaml", None)
    out = folder / "out.glb"
    report = bake_file(source, spec, out)
    return out, Reference.of(source, spec, report.sigma_scale)


@pytest.fixture(scope="module")
def page(three_chromium: str, request: pytest.FixtureRequest, tmp_path_factory) -> Iterator[dict]:
    name = request.param
    out, ref = _bake(name, tmp_path_factory.mktemp("gpu3"))
    server, url = serve_three("three_gpu.html", out)
    browser = Browser(three_chromium)
    try:
        browser.open(url)
        browser.evaluate(
            "new Promise((ok, no) => { const t0 = Date.now(); (function wait() {"
            " if (window.gpuReady) ok(true); else if (Date.now() - t0 > 60000)"
            " no(new Error('page not ready')); else setTimeout(wait, 50); })(); })"
        )
        assert browser.problems() == [], browser.problems()
        yield {"name": name, "browser": browser, "out": out, "ref": ref}
    finally:
        browser.close()
        server.shutdown()


def _pose(ref: Reference, state: dict):
    pose = ref.prep.rig.skeleton.rest_pose()
    for n, (q, t) in enumerate(zip(state["rotations"], state["translations"], strict=True)):
        if q is not None:
            pose = pose.with_rotation(n, np.asarray(q)).with_translation(n, np.asarray(t))
    return pose


def _jobs(page: dict) -> list[dict]:
    ref: Reference = page["ref"]
    rng = np.random.default_rng(7)
    skeleton = ref.prep.rig.skeleton
    jobs = [
        {"kind": "crossfade", "a": a, "b": b, "time": t, "offset": o, "weight": 0.5}
        for a, b, t, o in CROSSFADES[page["name"]]
    ]
    for sd in (0.3, 0.6, 1.0):
        rotations = {}
        for c in ref.prep.binding.controls:
            if c.kind == "rotation" and c.node is not None:
                r = Rotation.from_quat(skeleton.rest_rotation[c.node])
                rotations[str(c.node)] = (
                    (r * Rotation.from_rotvec(rng.normal(scale=sd, size=3))).as_quat().tolist()
                )
        jobs.append({"kind": "procedural", "rotations": rotations})
    if page["name"] == "gaussian":  # flexed and twisted between the examples (lower arm)
        node = ref.prep.binding.controls[-1].node
        rest = Rotation.from_quat(skeleton.rest_rotation[node])
        for flex, twist in [(40, 90), (50, 90), (60, 75), (140, 15)]:
            q = rest * Rotation.from_euler("XYZ", [twist, 0, flex], degrees=True)
            jobs.append({"kind": "procedural", "rotations": {str(node): q.as_quat().tolist()}})
    if page["name"] == "forearm":  # twisted between (and past) the examples, +-75 / +-150
        node = ref.prep.binding.controls[0].node
        rest = Rotation.from_quat(skeleton.rest_rotation[node])
        for twist in (-130, -110, 40, 100, 115, 165):
            q = rest * Rotation.from_euler("x", twist, degrees=True)
            jobs.append({"kind": "procedural", "rotations": {str(node): q.as_quat().tolist()}})
    return jobs


@pytest.mark.node
@pytest.mark.browser
@pytest.mark.parametrize(
    "page",
    ["elbow", "gaussian", "chain", "forearm", pytest.param("Fox", marks=pytest.mark.samples)],
    indirect=True,
)
def test_gpu_positions_equal_exact_wpsd(page: dict) -> None:
    ref: Reference = page["ref"]
    block = next(
        m["extras"]["psdbake"]
        for m in load(page["out"]).json["meshes"]
        if "psdbake" in m.get("extras", {})
    )
    first, count = block["targets"]["first"], block["targets"]["count"]
    diag = ref.prep.rig.bbox_diagonal()
    plain_ref = dataclasses.replace(ref, between=False)  # the bound's plain limit b_i
    old_ref = dataclasses.replace(ref, follow=False)  # the looser limit alone
    worst, moved, plain, old = 0.0, 0.0, 0.0, 0.0
    for job in _jobs(page):
        state = page["browser"].evaluate(f"gpu.run({json.dumps(job)})")
        gpu = np.asarray(state["positions"]).reshape(-1, 3)
        pose = _pose(ref, state)
        want = ref.posed(pose, first, count)[0]
        worst = max(worst, float(np.linalg.norm(gpu - want, axis=1).max()) / diag)
        moved = max(moved, float(np.linalg.norm(ref.deltas(pose)[0], axis=1).max()) / diag)
        other = plain_ref.posed(pose, first, count)[0]
        plain = max(plain, float(np.linalg.norm(gpu - other, axis=1).max()) / diag)
        other = old_ref.posed(pose, first, count)[0]
        old = max(old, float(np.linalg.norm(gpu - other, axis=1).max()) / diag)
    print(
        f"{page['name']}: GPU vs exact WPSD {worst:.3g} of the diagonal "
        f"(correctives up to {moved:.3g}; vs the plain-bound field {plain:.3g}, "
        f"the looser-limit-alone field {old:.3g})"
    )
    assert moved > 1e-3  # the poses drive correctives
    assert worst <= GOAL
    if page["name"] in BETWEEN_PAGES:  # issue 26: the shader's limit is looser between
        assert plain > 10 * GOAL
    if page["name"] in LENGTH_PAGES:  # ... and deep between follows the posed lengths
        assert old > 10 * GOAL


def _expected_normals(page: dict, block: dict, pose) -> np.ndarray:
    """World normals the vertex stage should give: the mesh's normals plus
    sum_k c_{u,k} n_ik (the file's NORMAL deltas, c from the file's tables at the pose)
    times the bound's factor, turned by each vertex's skin matrix, normalized."""
    ref: Reference = page["ref"]
    doc = load(page["out"])
    tables, positions, limit = read_gpu(doc, block)
    dn_k = read_gpu_normals(doc, block)
    rig = ref.prep.rig
    ev = DriverEvaluator.from_block(block["drivers"])
    inputs = control_inputs(
        block["drivers"]["controls"], rig.skeleton, rig.mesh, pose, rig.mesh_node
    )
    x = ev.space.features(ev.values_from_inputs(inputs))
    dq = ev.space.control_sq_distances(x, ev.features)
    c = row_weights(tables, dq)
    lin = ref.linear(pose)[0]
    raw = apply_rows(c, tables.row_index, positions)[0]
    factor = np.ones(raw.shape[0])
    if limit is not None:
        moved = np.linalg.norm(np.einsum("vab,vb->va", lin, raw), axis=1)
        lengths = read_gpu_lengths(doc, block)
        factor = bound_scale(moved, vertex_limits(tables, dq, limit, lengths)[0])
    n = rig.mesh.normals + apply_rows(c, tables.row_index, dn_k)[0] * factor[:, None]
    out = np.einsum("vab,vb->va", lin, n)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


@pytest.mark.node
@pytest.mark.browser
@pytest.mark.parametrize(
    "page", ["elbow", "gaussian", "chain", "forearm"], indirect=True
)  # Fox: no normals
def test_gpu_normals_follow(page: dict) -> None:
    """The normals get the examples' NORMAL deltas, blended by the same c and bound (the
    baked targets' linear rule), then skinning."""
    ref: Reference = page["ref"]
    block = next(
        m["extras"]["psdbake"]
        for m in load(page["out"]).json["meshes"]
        if "psdbake" in m.get("extras", {})
    )
    assert ref.prep.rig.mesh.target_count == 0  # the source has no targets of its own
    worst, turned = 0.0, 0.0
    for job in _jobs(page)[:4]:
        state = page["browser"].evaluate(f"gpu.run({json.dumps(job)})")
        gpu = np.asarray(state["normals"]).reshape(-1, 3)
        pose = _pose(ref, state)
        want = _expected_normals(page, block, pose)
        plain = ref.linear(pose)[0] @ ref.prep.rig.mesh.normals[..., None]
        plain = plain[..., 0] / np.linalg.norm(plain[..., 0], axis=1, keepdims=True)
        cos = np.clip(np.sum(gpu * want, axis=1), -1.0, 1.0)
        worst = max(worst, float(np.degrees(np.arccos(cos)).max()))
        turned = max(
            turned, float(np.degrees(np.arccos(np.clip(np.sum(plain * want, axis=1), -1, 1))).max())
        )
    print(
        f"{page['name']}: GPU normals vs expected {worst:.3g} deg "
        f"(the correctives turn them {turned:.3g} deg)"
    )
    assert turned > 1.0  # the correctives do turn normals
    assert worst <= NORMAL_DEG
