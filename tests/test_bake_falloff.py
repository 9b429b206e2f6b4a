"""solver.falloff through the bake: metadata block, live evaluator = baked curves."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_bake import ELBOW, _rig, write_case

from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.channels import sample_existing
from psdbake.bake.write.document import read_channel
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.rig.clips import read_clips, sample_clip


def _bake(tmp_path: Path, method: str, falloff: str):
    src, spec = write_case(tmp_path, ELBOW, "lowerarm", method=method)
    text = spec.read_text().replace(
        f"solver: {{method: {method}}}", f"solver: {{method: {method}, falloff: {falloff}}}"
    )
    spec.write_text(text)
    out = tmp_path / "out.glb"
    return out, bake_file(src, spec, out)


@pytest.mark.parametrize("falloff", ["auto", "0.4", "none"])
def test_live_drivers_apply_the_baked_falloff(tmp_path: Path, falloff: str) -> None:
    """At every key of the baked weights channel the live evaluator (metadata only) gives
    the baked weights, to the tolerance in vertex units, whatever the falloff."""
    out, report = _bake(tmp_path, "psd", falloff)
    doc, mesh, skeleton, _ = _rig(out)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    fo = block["drivers"].get("falloff")  # format 2: absent, never null
    if falloff == "none":
        assert fo is None
    else:
        assert fo["radius_modes"][0] == "none"  # the rest example covers nothing
        assert all(isinstance(r, float) for r in fo["radii"])  # one type per array
        if falloff == "0.4":
            assert fo["widths"][1:] == [0.4] * 3
    evaluator = DriverEvaluator.from_block(block["drivers"])
    clip = read_clips(doc)[0]
    index = next(
        c
        for c, ch in enumerate(doc.json["animations"][0]["channels"])
        if ch["target"]["path"] == "weights"
    )
    channel = read_channel(doc, clip.index, index)
    keys = channel.times.astype(np.float64)
    first = block["targets"]["first"]
    baked = sample_existing(channel, keys)[:, first:]
    node = skeleton.names.index("lowerarm")
    pose = sample_clip(skeleton, clip, keys)
    rel = (
        Rotation.from_quat(skeleton.rest_rotation[node]).inv()
        * Rotation.from_quat(pose.rotation[:, node])
    ).as_quat()
    targets = np.stack([t["POSITION"] for t in mesh.targets[first:]])
    scale = np.linalg.norm(targets, axis=2).max(axis=1)
    assert (np.abs(baked - evaluator.weights([rel])) @ scale).max() <= report.tolerance


def test_wpsd_bake_with_falloff_reproduces_examples(tmp_path: Path) -> None:
    _, report = _bake(tmp_path, "wpsd", "auto")
    assert all(e.residual < report.tolerance for e in report.examples)


@pytest.mark.slow
@pytest.mark.parametrize("value", ["-1", "wide"])
def test_cli_rejects_a_bad_falloff(tmp_path: Path, value: str) -> None:
    import subprocess
    import sys

    src, spec = write_case(tmp_path, ELBOW, "lowerarm")
    spec.write_text(
        spec.read_text().replace(
            "solver: {method: psd}", f"solver: {{method: psd, falloff: {value}}}"
        )
    )
    out = tmp_path / "out.glb"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "bake", str(src), str(spec), "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "falloff" in lines[0] and "spec.yaml" in lines[0], run.stderr
    assert not out.exists()


@pytest.mark.slow
def test_cli_bake_writes_the_falloff_block(tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    from psdbake.gltf.document import load

    src, spec = write_case(tmp_path, ELBOW, "lowerarm")
    spec.write_text(
        spec.read_text().replace("solver: {method: psd}", "solver: {method: psd, falloff: 0.5}")
    )
    out = tmp_path / "out.glb"
    run = subprocess.run(
        [sys.executable, "-m", "psdbake", "bake", str(src), str(spec), "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    block = load(out).json["meshes"][0]["extras"]["psdbake"]["drivers"]["falloff"]
    assert json.dumps(block["widths"][1:]) == "[0.5, 0.5, 0.5]"
