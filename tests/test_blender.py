"""Blender plays psdbake's bakes: Blender 5.0 as a Python module (``bpy==5.0.1``, its
glTF add-on 5.0.21) imports each bake headless with default options (tests/blender/probe.py,
one Blender subprocess for this module: bpy is heavy and global).

Bakes (through the installed command, defaults: ``output.weights: unit``): the elbow
fixture (PSD and WPSD specs) and, where ``../shared`` exists, Fox and CesiumMan, PSD and
WPSD, every skin joint a control (``controls: all``), DQS shapes as sculpts at clip keys.

Checked:
- every shape key value Blender plays at each weights key equals the channel there within
  5e-5 (the keys' times are float32 and Blender evaluates at frame = t x fps in float32);
- the evaluated mesh (depsgraph, Z up mapped back to glTF's Y up) equals three.js
  (tests/node/three_pose.mjs) within 1e-4 of the bounding-box diagonal beyond the unbaked
  rig's own Blender-three.js difference at the same times (Blender interpolates rotation
  keys component-wise, three.js by slerp: only the keys themselves agree exactly);
- after Blender's import -> export (``export_extras``): the psdbake block comes back a
  dict (not a repr string), and ``inspect``, ``inspect --curves``, a re-bake of the same
  spec and ``strip`` (through the re-bake) work.

Blender lives in its own venv (``make .venv-blender``): bpy 5.0.1 requires numpy<2, which
would downgrade the suite's numpy. Where it is not installed the module skips with one line.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import (
    BLENDER_PYTHON,
    FIXTURES,
    MISSING_SAMPLES,
    NODE_DIR,
    ROOT,
    SAMPLES,
)
from test_rig_three import _run_three

from psdbake.bake.curves.readback import read_bake
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips, sample_clip

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from fixtures.truth import load_rig as load_truth_rig  # noqa: E402
from fixtures.truth import truth_pose  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.slow]

PSDBAKE = ROOT / ".venv" / "bin" / "psdbake"
PROBE = Path(__file__).resolve().parent / "blender" / "probe.py"
WEIGHT_TOLERANCE = 5e-5
GEOMETRY_TOLERANCE = 1e-4  # of the diagonal, beyond the unbaked rig's own difference
TIMES_PER_CLIP = 8
SAMPLE_RIGS = {
    "Fox": ("Fox/glTF-Binary/Fox.glb", 3),
    "CesiumMan": ("CesiumMan/glTF/CesiumMan.gltf", 6),
}


def _have_bpy() -> bool:
    if not BLENDER_PYTHON.exists():
        return False
    probe = subprocess.run(
        [str(BLENDER_PYTHON), "-c", "import bpy"], capture_output=True, timeout=120, check=False
    )
    return probe.returncode == 0


def _run(cmd: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900, check=False)


def _sample_spec(model: str, method: str, folder: Path) -> tuple[Path, Path]:
    """Spec: every skin joint a control, DQS sculpts at ``per_clip`` keys of each clip."""
    rel, per_clip = SAMPLE_RIGS[model]
    src = SAMPLES / rel
    rig = load_truth_rig(src)
    lines = ["psdbake: 1", f"mesh: {rig.mesh.index}", f"solver: {{method: {method}}}"]
    lines += ["controls: all", "examples:"]
    for clip in rig.clips:
        if model == "Fox" and clip.name == "Survey":
            continue  # the examples come from the gaits; Survey plays far from them
        keys = clip.keyframe_times()
        for k in np.linspace(1, keys.size - 2, per_clip).round().astype(int):
            t = float(keys[k])
            pose = sample_clip(rig.skeleton, clip, np.array([t]))
            name = f"{clip.name}_{k}"
            np.save(folder / f"{name}.npy", truth_pose(rig, pose).astype(np.float32))
            lines += [f"  - name: {name}", f"    pose: {_explicit(rig.skeleton, pose)}"]
            lines += [f"    sculpt: {name}.npy"]
    spec = folder / f"{model}.{method}.yaml"
    spec.write_text("\n".join(lines) + "\n")
    return src, spec


def _explicit(skeleton, pose) -> str:
    """The pose as joint rotations and translations by node name, not as a clip time:
    Blender's export resamples clips (Fox's Run comes back 1.125 s long, not 1.158 s, its
    keys up to 0.012 off in quaternion units), so a re-bake of its export needs the poses
    themselves."""
    joints, moves = {}, {}
    for n, node in enumerate(skeleton.names):
        if not np.allclose(pose.rotation[0, n], skeleton.rest_rotation[n], atol=0):
            joints[node] = {"quaternion": pose.rotation[0, n].tolist()}
        if not np.allclose(pose.translation[0, n], skeleton.rest_translation[n], atol=0):
            moves[node] = pose.translation[0, n].tolist()
    return json.dumps({"joints": joints, "translations": moves})


def _cases(tmp: Path) -> dict[str, tuple[Path, Path]]:
    """name -> (unbaked source, spec)."""
    cases = {
        "elbow_psd": (FIXTURES / "elbow/elbow.glb", FIXTURES / "elbow/elbow.psd.yaml"),
        "elbow_wpsd": (FIXTURES / "elbow/elbow.glb", FIXTURES / "elbow/elbow.wpsd.yaml"),
    }
    if SAMPLES.is_dir():
        for model in SAMPLE_RIGS:
            for method in ("psd", "wpsd"):
                folder = tmp / f"{model}_{method}"
                folder.mkdir()
                cases[f"{model}_{method}"] = _sample_spec(model, method, folder)
    return cases


def _times(path: Path) -> dict[str, list[float]]:
    """Per clip with driver curves: TIMES_PER_CLIP of its weights keys, evenly spread."""
    view = read_bake(load(path))
    out = {}
    for clip in view.clips():
        keys = view.curves_of(clip)[0].times.astype(np.float64)
        pick = np.unique(np.linspace(0, keys.size - 1, TIMES_PER_CLIP).round().astype(int))
        out[clip] = [float(t) for t in keys[pick]]
    return out


def _tracks(path: Path, times: dict[str, list[float]]) -> list[dict]:
    """The probe's clips: Blender names the track of an unnamed glTF animation Anim_<i>."""
    anims = load(path).json.get("animations", [])
    index = {c.name: c.index for c in read_clips(load(path))}
    return [
        {"clip": c, "track": anims[index[c]].get("name") or f"Anim_{index[c]}", "times": t}
        for c, t in times.items()
    ]


@pytest.fixture(scope="module")
def played(tmp_path_factory: pytest.TempPathFactory, blender_python: Path) -> dict:
    """Every case baked, its source and bake played in Blender and in three.js, and the
    bake exported again from Blender."""
    tmp = tmp_path_factory.mktemp("blender")
    cases, jobs, out = _cases(tmp), [], {}
    for name, (src, spec) in cases.items():
        baked = tmp / f"{name}.glb"
        proc = _run([str(PSDBAKE), "bake", str(src), str(spec), "-o", str(baked), "--quiet"])
        assert proc.returncode == 0, f"{name}: {proc.stderr[-2000:]}"
        times = _times(baked)
        out[name] = {"src": src, "spec": spec, "baked": baked, "times": times}
        out[name]["export"] = tmp / f"{name}.blender.glb"
        clips = _tracks(baked, times)
        jobs.append({"file": str(baked), "clips": clips, "export": str(out[name]["export"])})
        jobs.append({"file": str(src), "clips": clips, "export": ""})
    (tmp / "jobs.json").write_text(json.dumps(jobs))
    proc = _run([str(blender_python), str(PROBE), str(tmp / "jobs.json"), str(tmp / "out.json")])
    assert proc.returncode == 0, proc.stderr[-3000:]
    results = json.loads((tmp / "out.json").read_text())
    for k, name in enumerate(cases):
        out[name]["blender"], out[name]["blender_src"] = results[2 * k], results[2 * k + 1]
    return out


CASE_NAMES = ["elbow_psd", "elbow_wpsd"] + [
    pytest.param(f"{m}_{method}", marks=pytest.mark.samples)
    for m in SAMPLE_RIGS
    for method in ("psd", "wpsd")
]


def _case(played: dict, name: str) -> dict:
    if name not in played:
        pytest.skip(MISSING_SAMPLES)
    return played[name]


def _baked_object(result: dict, names: list[str]) -> dict:
    """The Blender object whose shape keys end with psdbake's targets."""
    for obj in result["objects"]:
        if obj["shape_keys"][-len(names) :] == names:
            return obj
    raise AssertionError(f"no Blender object has shape keys {names}")


@pytest.mark.parametrize("name", CASE_NAMES)
def test_blender_plays_the_channels(played: dict, name: str) -> None:
    case = _case(played, name)
    view = read_bake(load(case["baked"]))
    obj = _baked_object(case["blender"], view.target_names)
    first = len(obj["shape_keys"]) - len(view.target_names)
    worst = 0.0
    for frame in case["blender"]["frames"]:
        curves = view.curves_of(frame["clip"])
        want = np.array([c.sample(np.array([frame["time"]]))[0] for c in curves])
        got = np.asarray(frame["values"][obj["name"]][first:])
        worst = max(worst, float(np.abs(got - want).max()))
        assert np.all((want >= 0) & (want <= 1)), (name, "a unit bake's weight left [0, 1]")
    print(f"{name}: Blender shape keys vs channels, max {worst:.3g}")
    assert worst <= WEIGHT_TOLERANCE, (name, worst)


def _blender_vs_three(result: dict, path: Path, times: dict[str, list[float]]) -> np.ndarray:
    """(frames, V, 3) Blender - three.js per vertex, over the posed diagonal of each frame."""
    clips = {c.name: c.index for c in read_clips(load(path))}
    jobs = [{"clip": clips[c], "times": t} for c, t in times.items()]
    three = _run_three(NODE_DIR, path, jobs)
    out = []
    for frame, theirs in zip(result["frames"], three["frames"], strict=True):
        assert abs(frame["time"] - theirs["time"]) < 1e-9
        ref = np.concatenate([np.asarray(p).reshape(-1, 3) for p in theirs["positions"]])
        mine = next(
            np.asarray(p).reshape(-1, 3) for p in frame["positions"].values() if len(p) == ref.size
        )
        out.append((mine - ref) / float(np.linalg.norm(ref.max(axis=0) - ref.min(axis=0))))
    return np.stack(out)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_blender_geometry_equals_three(played: dict, name: str, node_tools: Path) -> None:
    """Blender's evaluated bake against three.js's, beyond what the two already differ by
    on the unbaked rig at the same times (vertex by vertex: the difference of the two
    differences), within 1e-4 of the diagonal."""
    case = _case(played, name)
    baked = _blender_vs_three(case["blender"], case["baked"], case["times"])
    rig = _blender_vs_three(case["blender_src"], case["src"], case["times"])
    beyond = float(np.linalg.norm(baked - rig, axis=2).max())
    raw = (float(np.linalg.norm(baked, axis=2).max()), float(np.linalg.norm(rig, axis=2).max()))
    print(f"{name}: Blender vs three.js {raw[0]:.3g} of the diagonal (unbaked rig {raw[1]:.3g}),"
          f" beyond the rig's own {beyond:.3g}")  # fmt: skip
    assert beyond <= GEOMETRY_TOLERANCE, (name, beyond)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_blender_round_trip_keeps_the_bake(played: dict, name: str, tmp_path: Path) -> None:
    case = _case(played, name)
    obj = next(o for o in case["blender"]["objects"] if o["extras_type"] != "absent")
    assert obj["extras_type"] == "IDPropertyGroup", "the block became a string in Blender"
    exported = case["export"]
    inspect = _run([str(PSDBAKE), "inspect", "--json", str(exported)])
    assert inspect.returncode == 0, inspect.stderr
    heads = [m["psdbake"] for m in json.loads(inspect.stdout)["meshes"] if m.get("psdbake")]
    want = read_bake(load(case["baked"]))
    assert [h["targets"] for h in heads] == [len(want.target_names)]
    assert heads[0]["weights"] == "unit"
    curves = _run([str(PSDBAKE), "inspect", "--curves", str(exported)])
    assert curves.returncode == 0, curves.stderr
    view = read_bake(load(exported))
    assert len(view.clips()) == len(case["times"])
    rebaked = tmp_path / "rebaked.glb"
    proc = _run([str(PSDBAKE), "bake", str(exported), str(case["spec"]), "-o", str(rebaked)])
    assert proc.returncode == 0, proc.stderr[-2000:]
    again = load(rebaked)
    names = again.json["meshes"][view.mesh_index]["extras"]["targetNames"]
    # the strip took the first bake out: the mesh holds the re-bake's targets only (the
    # samples have none of their own); WPSD may choose another basis size on the mesh
    # Blender split (CesiumMan: 3,273 -> 4,552 vertices)
    assert names == read_bake(again).target_names
    if name.endswith("_psd"):
        assert names == view.target_names
