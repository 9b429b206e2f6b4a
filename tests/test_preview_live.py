"""The preview page's live pose: sliders turn the driver joints and psdbake's runtime (the
page's copy of runtime/js) drives the correctives, in headless Chromium.

On the elbow (PSD) and shoulder bakes: the page's vendored runtime is runtime/js/index.js
byte for byte and passes its selfTest in the page; after turning the driver joints by
hand over a clip pose, the page's weights equal ``DriverEvaluator`` at the page's joint
rotations within 1e-9 (those are psdbake's within 1e-6: three samples the clip) and its
baked mesh equals the installed ``psdbake pose --drive`` (same clip time, the turned
rotations as ``--joint``) within 1e-5 of the bounding-box diagonal.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from browser import Browser, file_url, find_chromium
from conftest import MISSING_CHROMIUM, ROOT
from scipy.spatial.transform import Rotation

from psdbake.app.preview import write_preview
from psdbake.bake.pipeline import bake_file
from psdbake.bake.sculpts.formats import read_positions
from psdbake.bake.spec.rigging import load_rig
from psdbake.bake.write.live import control_inputs
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.gltf.document import load
from psdbake.rig.clips import sample_clip

BIN = Path(sys.executable).parent
SPECS = [ROOT / "fixtures/elbow/elbow.psd.yaml", ROOT / "fixtures/shoulder/shoulder.psd.yaml"]
# degrees, rotation vector per control (about the joint's local axes), over the clip pose
TURNS = [[10.0, -20.0, 55.0], [-30.0, 15.0, 40.0], [5.0, 25.0, -35.0]]


def test_vendored_runtime_is_runtime_js() -> None:
    vendored = ROOT / "psdbake/app/assets/psdbake-runtime.js"
    assert vendored.read_bytes() == (ROOT / "runtime/js/index.js").read_bytes()


@pytest.fixture(scope="module")
def chromium() -> str:
    exe = find_chromium()
    if exe is None:
        pytest.skip(MISSING_CHROMIUM)
    return exe


@pytest.mark.slow
@pytest.mark.parametrize("spec", SPECS, ids=[p.name for p in SPECS])
def test_live_pose_in_the_preview_equals_pose_drive(
    spec: Path, chromium: str, tmp_path: Path
) -> None:
    baked = tmp_path / "baked.glb"
    bake_file(spec.parent / f"{spec.parent.name}.glb", spec, baked)
    page = write_preview(baked, tmp_path / "page.html")
    doc = load(baked)
    rig = load_rig(doc, 0)
    block = doc.json["meshes"][rig.mesh.index]["extras"]["psdbake"]
    controls = block["drivers"]["controls"]
    turns = [TURNS[i % len(TURNS)] for i in range(len(controls))]
    with Browser(chromium) as browser:
        browser.open(file_url(page))
        browser.evaluate("psdbake.ready.then(() => true)")
        result = browser.evaluate("psdbake.liveSelfTest()")
        assert result["ok"] and result["maxError"] <= 1e-9, result
        clip = browser.evaluate("psdbake.clips()")[0]
        t = browser.evaluate("psdbake.seek(0.4)")
        weights = np.asarray(browser.evaluate(f"psdbake.liveTurns({turns})"))
        positions = np.asarray(browser.evaluate("psdbake.positions('baked')")).reshape(-1, 3)
        packed = np.asarray(browser.evaluate("psdbake.liveInputs()"))
        assert browser.problems() == [], browser.problems()
    # psdbake at the same pose: the clip at t, then local = local * exp(turn) per control
    base = sample_clip(rig.skeleton, next(c for c in rig.clips if c.name == clip), np.array([t]))
    joints = {}
    pose = base
    for c, turn in zip(controls, turns, strict=True):
        if c["kind"] != "rotation":
            continue
        local = Rotation.from_quat(base.rotation[0, c["node"]])
        q = (local * Rotation.from_rotvec(np.radians(turn))).as_quat()
        joints[c["node_name"]] = q
        pose = pose.with_rotation(c["node"], q)
    # the page's inputs are that pose (three samples the clip to ~1e-8, not bit for bit)
    inputs = control_inputs(controls, rig.skeleton, rig.mesh, pose, rig.mesh_node)
    ours = np.concatenate([np.atleast_1d(v[0]) for v in inputs])
    assert np.abs(packed - ours).max() <= 1e-6
    # and the page's weights are the reference's at the page's own inputs
    ev = DriverEvaluator.from_block(block["drivers"])
    sizes = np.cumsum([0] + [{"rotation": 4, "translation": 3}.get(c["kind"], 1) for c in controls])
    at_page = [packed[a:b].reshape(1, -1) for a, b in zip(sizes[:-1], sizes[1:], strict=True)]
    expected = ev.weights(ev.values_from_inputs(at_page))[0]
    assert np.abs(weights - expected).max() <= 1e-9
    assert np.abs(expected).max() > 1e-2  # a corrective is on
    out = tmp_path / "driven.npy"
    args = [f"--joint={n}=quat:{','.join(repr(float(v)) for v in q)}" for n, q in joints.items()]
    cmd = [str(BIN / "psdbake"), "pose", str(baked), "-a", clip, "-t", repr(t), *args]
    done = subprocess.run([*cmd, "--drive", "-o", str(out)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    want = read_positions(out)
    diagonal = float(np.linalg.norm(np.ptp(want, axis=0)))
    assert np.abs(positions - want).max() <= 1e-5 * diagonal
