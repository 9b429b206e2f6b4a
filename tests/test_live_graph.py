"""``output.live: interactivity``: psdbake's drivers as a KHR_interactivity graph, run by
Babylon.js 9 (NullEngine, @babylonjs/loaders pinned in tests/node; tests/node/babylon_graph.mjs).

- the morph weights the graph sets equal runtime/js's (psdbake's reference runtime, itself
  within 1e-9 of the Python evaluator) at the pose Babylon holds, within 1e-9 (the issue's
  goal is 1e-6), at random poses of the control joints, on the fixtures (PSD and WPSD,
  swing_twist, scalar controls) and on Fox and CesiumMan (rotvec, swing, twist; gaussian and
  inverse multiquadric; clamp and bounded normalize; falloff);
- the file plays on load: the graph starts the live copy of clip 0, and at every frame its
  weights are the runtime's at that frame's pose;
- the extension is in extensionsUsed only, the Khronos validator reports no errors, and a
  re-bake without ``output.live`` takes the graph and the copy out again.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import ROOT
from gltf_validator import validate
from scipy.spatial.transform import Rotation

from psdbake.bake.pipeline import bake_file
from psdbake.gltf.document import load

FIXTURES = ROOT / "fixtures"
CASES = ["elbow.psd", "elbow.wpsd", "finger.psd", "shoulder.psd", "morphs.psd"]
TOLERANCE = 1e-9


def _live_spec(case: str, folder: Path, live: str = "interactivity") -> Path:
    """The fixture's spec with ``output.live`` set and absolute sculpt paths."""
    base = FIXTURES / case.split(".")[0]
    spec = yaml.safe_load((base / f"{case}.yaml").read_text())
    spec.setdefault("output", {})["live"] = live
    for e in spec["examples"]:
        if "sculpt" in e:
            e["sculpt"] = str((base / e["sculpt"]).resolve())
    path = folder / f"{case}.{live}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def bake_live(case: str, folder: Path) -> Path:
    out = folder / f"{case}.live.glb"
    bake_file(
        FIXTURES / case.split(".")[0] / f"{case.split('.')[0]}.glb", _live_spec(case, folder), out
    )
    return out


def run_graph(node_tools: Path, glb: Path, jobs: list[dict], tmp_path: Path) -> dict:
    path = tmp_path / f"{glb.stem}.jobs.json"
    path.write_text(json.dumps(jobs))
    proc = subprocess.run(
        ["node", str(node_tools / "babylon_graph.mjs"), str(glb), str(path)],
        cwd=node_tools,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout)


def random_jobs(glb: Path, rng: np.random.Generator, count: int, sd: float) -> list[dict]:
    """Poses with every rotation control's joint turned by a random rotation vector (sd
    radians per axis) over its rest, translations at rest."""
    doc = load(glb)
    block = next(
        m["extras"]["psdbake"] for m in doc.json["meshes"] if "psdbake" in m.get("extras", {})
    )
    jobs = []
    for _ in range(count):
        locals_ = {}
        for c in block["drivers"]["controls"]:
            if c["kind"] != "rotation":
                continue
            rest = Rotation.from_quat(c["rest_rotation"])
            q = (rest * Rotation.from_rotvec(rng.normal(0.0, sd, 3))).as_quat()
            t = doc.json["nodes"][c["node"]].get("translation", [0.0, 0.0, 0.0])
            locals_[str(c["node"])] = [*q.tolist(), *t]
        jobs.append({"locals": locals_})
    return jobs


def _error(job: dict) -> float:
    graph, reference = np.array(job["influences"], float), np.array(job["reference"], float)
    assert graph.shape == reference.shape and np.all(np.isfinite(graph))
    return float(np.max(np.abs(graph - reference)))


@pytest.mark.parametrize("case", CASES)
def test_graph_weights_equal_runtime(case: str, node_tools: Path, tmp_path: Path) -> None:
    glb = bake_live(case, tmp_path)
    rng = np.random.default_rng(25)
    out = run_graph(node_tools, glb, random_jobs(glb, rng, 12, 0.8), tmp_path)
    errors = [_error(j) for j in out["jobs"]]
    moved = max(float(np.max(np.abs(j["reference"]))) for j in out["jobs"])
    assert moved > 0.05, "the random poses drive no corrective: the test would prove nothing"
    assert max(errors) <= TOLERANCE, errors


def test_graph_plays_on_load(node_tools: Path, tmp_path: Path) -> None:
    glb = bake_live("elbow.psd", tmp_path)
    out = run_graph(node_tools, glb, [{"frames": 10, "interval": 40}], tmp_path)
    assert out["playing"] == ["Flex (live drivers)"]
    frames = out["jobs"][0]["frames"]
    poses = {tuple(np.round(f["inputs"], 6)) for f in frames}
    assert len(poses) == len(frames), "the clip does not move the joint every frame"
    assert max(float(np.max(np.abs(f["influences"]))) for f in frames) > 0.05
    assert max(_error(f) for f in frames) <= TOLERANCE


@pytest.mark.slow
def test_graph_file_is_valid_and_optional(node_tools: Path, tmp_path: Path) -> None:
    """Through the installed command (the README's promise)."""
    glb = tmp_path / "elbow.live.glb"
    source = FIXTURES / "elbow/elbow.glb"
    spec = _live_spec("elbow.psd", tmp_path)
    cmd = [str(ROOT / ".venv/bin/psdbake"), "bake", str(source), str(spec), "-o", str(glb)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    doc = load(glb)
    assert "KHR_interactivity" in doc.json["extensionsUsed"]
    assert "KHR_interactivity" not in doc.json.get("extensionsRequired", [])
    names = [a.get("name") for a in doc.json["animations"]]
    assert names == ["Flex", "Flex (live drivers)"]
    baked = validate(FIXTURES / "elbow/elbow.glb", node_tools)
    report = validate(glb, node_tools)
    assert report["numErrors"] == 0 == baked["numErrors"], report["codes"]
    new = {c for c in report["codes"] if c[0] == "warning"} - {
        c for c in baked["codes"] if c[0] == "warning"
    }
    assert not new, new


def test_rebake_without_live_removes_graph(tmp_path: Path) -> None:
    glb = bake_live("elbow.psd", tmp_path)
    again = tmp_path / "again.glb"
    bake_file(glb, _live_spec("elbow.psd", tmp_path, live="off"), again)
    doc = load(again)
    assert "KHR_interactivity" not in doc.json.get("extensionsUsed", [])
    assert "KHR_interactivity" not in doc.json.get("extensions", {})
    assert [a.get("name") for a in doc.json["animations"]] == ["Flex"]
    twice = tmp_path / "twice.glb"
    bake_file(glb, _live_spec("elbow.psd", tmp_path), twice)  # live again: one copy, one graph
    doc = load(twice)
    assert [a.get("name") for a in doc.json["animations"]] == ["Flex", "Flex (live drivers)"]
    assert len(doc.json["extensions"]["KHR_interactivity"]["graphs"]) == 1


@pytest.mark.slow
def test_unsupported_kernel_is_a_spec_error(tmp_path: Path) -> None:
    spec = yaml.safe_load(_live_spec("elbow.psd", tmp_path).read_text())
    spec["solver"]["kernel"] = "thin_plate"
    path = tmp_path / "tps.yaml"
    path.write_text(yaml.safe_dump(spec))
    out = tmp_path / "tps.glb"
    proc = subprocess.run(
        [
            str(ROOT / ".venv/bin/psdbake"),
            "bake",
            str(FIXTURES / "elbow/elbow.glb"),
            str(path),
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert "output.live" in proc.stderr and "thin_plate" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.samples
@pytest.mark.parametrize("model", ["Fox", "CesiumMan"])
def test_graph_on_sample_rigs(model: str, node_tools: Path, tmp_path: Path) -> None:
    from conftest import require_samples
    from live_rigs import RIGS, bake_live_rig

    require_samples()
    rig = RIGS[model]
    rig = dataclasses.replace(rig, solver=[*rig.solver, "output: {live: interactivity}"])
    glb = bake_live_rig(rig, tmp_path / model)
    out = run_graph(node_tools, glb, random_jobs(glb, np.random.default_rng(7), 8, 0.4), tmp_path)
    errors = [_error(j) for j in out["jobs"]]
    assert max(float(np.max(np.abs(j["reference"]))) for j in out["jobs"]) > 0.05
    assert max(errors) <= TOLERANCE, errors


def test_live_with_helper_joints_is_a_spec_error(tmp_path: Path) -> None:
    from psdbake.bake.spec.loader import load_spec
    from psdbake.errors import SpecError

    spec = yaml.safe_load(_live_spec("elbow.psd", tmp_path).read_text())
    spec["output"]["encoding"] = "joints"
    path = tmp_path / "joints.yaml"
    path.write_text(yaml.safe_dump(spec))
    with pytest.raises(SpecError, match="interactivity drives morph targets"):
        load_spec(path)
