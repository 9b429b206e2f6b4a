"""three.js with psdbake's live drivers (runtime/js/three.js) in headless Chromium.

The Fox and CesiumMan bakes of tests/live_rigs.py, loaded by GLTFLoader in a page
(tests/node/three_live.html, served over http), posed by AnimationMixer cross-fades (Walk
into Run 50/50 at several times; CesiumMan's walk with itself half a cycle apart) and by
procedural poses (random joint rotations on the driver joints and a few others, as IK
gives), the adapter's update() run after the mixer. The page's skinned vertex positions
(SkinnedMesh.getVertexPosition) must equal psdbake's at the same pose within 1e-5 of the
bounding-box diagonal:

- procedural poses: the installed ``psdbake pose --joint NAME=quat:... --drive``;
- cross-fades: the same library path (:func:`psdbake.bake.write.live.drive_pose`, then
  ``pose_mesh``) at the page's blended node TRS (``pose`` has no option to set a
  translation, and Walk/Run move the hip).

Printed (``-s``): the max error of the live result and of LBS against the DQS truth
(fixtures/truth.py) at those poses, the figure docs/drivers-format.md quotes.
"""

from __future__ import annotations

import http.server
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from browser import Browser, serve_three
from conftest import ROOT, require_samples
from live_rigs import RIGS, bake_live_rig
from scipy.spatial.transform import Rotation

from psdbake.bake.sculpts.formats import read_positions
from psdbake.bake.spec.rigging import load_rig
from psdbake.bake.write.live import drive_pose
from psdbake.gltf.document import load
from psdbake.rig.clips import find_clip, sample_clip
from psdbake.rig.evaluate import pose_mesh

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import lbs_pose, truth_pose  # noqa: E402

pytestmark = [pytest.mark.samples, pytest.mark.browser]
BIN = Path(sys.executable).parent
LIMIT = 1e-5  # of the bounding-box diagonal
CROSSFADES = {
    "Fox": [("Walk", "Run", t, 0.0) for t in (0.1, 0.3, 0.45, 0.6, 0.7)],
    "CesiumMan": [("animation_0", "animation_0", t, 0.3) for t in (0.2, 0.5, 0.9)],
}
#: procedural poses: a clip pose, then the driver joints and a few others turned by a random
#: rotation vector (sd 0.15 rad per axis), as IK foot placement would
PROCEDURAL = {"Fox": ("Walk", (0.2, 0.5, 0.8)), "CesiumMan": ("animation_0", (0.4, 1.0, 1.6))}


@pytest.fixture(scope="module")
def bakes(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    require_samples()
    root = tmp_path_factory.mktemp("live3")
    return {name: bake_live_rig(rig, root / name) for name, rig in RIGS.items()}


def _serve(model: Path) -> tuple[http.server.ThreadingHTTPServer, str]:
    return serve_three("three_live.html", model, resources=True)


@pytest.fixture(scope="module")
def pages(three_chromium: str, bakes: dict[str, Path]) -> Iterator[dict[str, Browser]]:
    opened: dict[str, Browser] = {}
    servers = []
    try:
        for name, path in bakes.items():
            server, url = _serve(path)
            servers.append(server)
            browser = Browser(three_chromium)
            opened[name] = browser
            browser.open(url)
            browser.evaluate(
                "new Promise((ok, no) => { const t0 = Date.now(); (function wait() {"
                " if (window.liveReady) ok(true); else if (Date.now() - t0 > 30000)"
                " no(new Error('page not ready')); else setTimeout(wait, 50); })(); })"
            )
            assert browser.problems() == [], browser.problems()
        yield opened
    finally:
        for b in opened.values():
            b.close()
        for s in servers:
            s.shutdown()


def _pose_from_page(doc_rig, state: dict):
    """The page's node TRS as a one-frame NodePose."""
    pose = doc_rig.skeleton.rest_pose()
    for n, (q, t) in enumerate(zip(state["rotations"], state["translations"], strict=True)):
        if q is None:
            continue
        pose = pose.with_rotation(n, np.asarray(q)).with_translation(n, np.asarray(t))
    return pose


def _truth_report(name: str, rig, pose, live: np.ndarray) -> tuple[float, float]:
    truth = truth_pose(rig, pose)
    lbs = lbs_pose(rig, pose)
    return (
        float(np.linalg.norm(live - truth, axis=1).max()),
        float(np.linalg.norm(lbs - truth, axis=1).max()),
    )


@pytest.mark.node
@pytest.mark.parametrize("model", list(RIGS))
def test_three_selftest(model: str, pages: dict[str, Browser]) -> None:
    (result,) = pages[model].evaluate("live.selfTest()")
    assert result["ok"] and result["maxError"] <= 1e-9, result


@pytest.mark.node
@pytest.mark.parametrize("model", list(RIGS))
def test_three_crossfade_equals_drive(
    model: str, pages: dict[str, Browser], bakes: dict[str, Path]
) -> None:
    doc = load(bakes[model])
    rig = load_rig(doc, 0)
    block = doc.json["meshes"][rig.mesh.index]["extras"]["psdbake"]
    first = block["targets"]["first"]
    diag = rig.bbox_diagonal()
    worst, ratios = 0.0, []
    for a, b, t, offset in CROSSFADES[model]:
        job = {"kind": "crossfade", "a": a, "b": b, "time": t, "offset": offset, "weight": 0.5}
        state = pages[model].evaluate(f"live.run({json.dumps(job)})")
        page = np.asarray(state["positions"]).reshape(-1, 3)
        pose = _pose_from_page(rig, state)
        driven = drive_pose(block, rig.mesh, rig.skeleton, pose, rig.mesh_node)
        expected = pose_mesh(rig.mesh, rig.skeleton, rig.skin, driven, rig.mesh_node)
        worst = max(worst, float(np.linalg.norm(page - expected, axis=1).max()) / diag)
        w = driven.weights[rig.mesh_node][0, first:]
        assert np.abs(np.asarray(state["influences"][first:]) - w).max() <= 1e-9
        assert np.abs(w).max() > 1e-3  # a corrective is on at the blend
        ratios.append(_truth_report(model, rig, pose, expected))
    live_err, lbs_err = np.max(ratios, axis=0)
    print(
        f"{model} cross-fade: page vs drive {worst:.3g} of the diagonal; vs DQS truth: "
        f"live {live_err:.4g}, LBS {lbs_err:.4g} (live/LBS {live_err / lbs_err:.3f})"
    )
    assert worst <= LIMIT


@pytest.mark.node
@pytest.mark.slow
@pytest.mark.parametrize("model", list(RIGS))
def test_three_procedural_equals_pose_drive(
    model: str, pages: dict[str, Browser], bakes: dict[str, Path], tmp_path: Path
) -> None:
    doc = load(bakes[model])
    rig = load_rig(doc, 0)
    block = doc.json["meshes"][rig.mesh.index]["extras"]["psdbake"]
    controls = [c["node"] for c in block["drivers"]["controls"]]
    others = [int(j) for j in rig.skin.joints[1:6] if int(j) not in controls]
    rng = np.random.default_rng(5)
    diag = rig.bbox_diagonal()
    worst, ratios = 0.0, []
    clip_name, times = PROCEDURAL[model]
    clip = find_clip(rig.clips, clip_name)
    for t in times:
        base = sample_clip(rig.skeleton, clip, np.array([t]))
        rotations = {}
        for n in controls + others:
            local = Rotation.from_quat(base.rotation[0, n])
            rotations[n] = (local * Rotation.from_rotvec(rng.normal(0, 0.15, 3))).as_quat()
        job = {
            "kind": "procedural",
            "clip": clip_name,
            "time": t,
            "rotations": {str(n): q.tolist() for n, q in rotations.items()},
        }
        state = pages[model].evaluate(f"live.run({json.dumps(job)})")
        page = np.asarray(state["positions"]).reshape(-1, 3)
        out = tmp_path / "driven.npy"
        args = [
            f"--joint={rig.skeleton.names[n]}=quat:{','.join(repr(float(v)) for v in q)}"
            for n, q in rotations.items()
        ]
        cmd = [str(BIN / "psdbake"), "pose", str(bakes[model]), "-a", clip_name, "-t", repr(t)]
        cmd += [*args, "--drive", "-o", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True, check=False)
        assert done.returncode == 0, done.stderr
        expected = read_positions(out)  # float32 storage: 6e-8 relative
        worst = max(worst, float(np.linalg.norm(page - expected, axis=1).max()) / diag)
        pose = _pose_from_page(rig, state)
        ratios.append(_truth_report(model, rig, pose, expected))
    live_err, lbs_err = np.max(ratios, axis=0)
    print(
        f"{model} procedural: page vs pose --drive {worst:.3g} of the diagonal; vs DQS truth: "
        f"live {live_err:.4g}, LBS {lbs_err:.4g} (live/LBS {live_err / lbs_err:.3f})"
    )
    assert worst <= LIMIT
