"""Deformation quality of bakes of the production character (issue 26's Goals).

``python -m bench.character_quality [--solver K=V ...] [--output K=V ...] [--name N]``
bakes :mod:`bench.make_character`'s case with the installed ``psdbake`` (the case's
specs, with the given fields set), reads the baked file back with psdbake's rig layer and
plays its clips as an engine does (morph weights from the baked channels, morph then LBS).
Against the truth (DQS of the original rig at the same pose), per pose set, the RMS vertex
error over the set's poses and vertices divided by LBS's:

- **examples**: the 17 example keys (Walk every 4th from 2, Run every 2nd from 1);
- **held-out**: every other Walk and Run key that is not an example's pose;
- **far**: every key of the five other clips (Idle, Jump, Wave, Crouch, Turn), and how
  many of those poses the bake **harms** (RMS or max error more than 5% above LBS's).

Prints one line per bake; ``--json F`` writes the figures.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bench import make_character as mc
from fixtures.truth import dqs, lbs_pose, load_rig
from psdbake.rig.clips import sample_clip
from psdbake.rig.skeleton import joint_matrices

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "bench" / "out" / "character"
EXE = Path(sys.executable).parent / "psdbake"
HARM = 1.05


def pose_sets(rig) -> dict[str, list[tuple[str, float]]]:
    """(clip, time) per set; held-out keys whose pose equals an example's are left out."""
    clips = {c.name: c for c in rig.clips}
    examples = [(c, float(clips[c].keyframe_times()[k])) for c, k in mc.example_keys()]
    chosen = {(c, round(t, 6)) for c, t in examples}
    held, far = [], []
    for name, clip in clips.items():
        for t in clip.keyframe_times():
            if name not in mc.EXAMPLE_CLIPS:
                far.append((name, float(t)))
            elif (name, round(float(t), 6)) not in chosen:
                held.append((name, float(t)))
    rot = {}
    for c, t in examples + held:
        rot[(c, t)] = sample_clip(rig.skeleton, clips[c], [t]).rotation[0]
    ex_rot = [rot[e] for e in examples]
    held = [h for h in held if min(np.abs(rot[h] - r).max() for r in ex_rot) > 1e-6]
    return {"examples": examples, "held-out": held, "far": far}


def errors(original, baked, poses: list[tuple[str, float]]) -> dict[str, float]:
    """RMS ratio to LBS over the poses, and the count of harmed poses."""
    clips = {c.name: c for c in baked.clips}
    plain = {c.name: c for c in original.clips}
    diag = original.bbox_diagonal()
    mesh = original.mesh
    sq_bake = sq_lbs = 0.0
    harmed = 0
    for name, t in poses:
        pose = sample_clip(baked.skeleton, clips[name], [t])
        mats = joint_matrices(original.skin, original.skeleton.global_matrices(pose))[0]
        truth = dqs(mesh.positions, mesh.joints, mesh.weights, mats)
        e_b = np.linalg.norm(lbs_pose(baked, pose) - truth, axis=1) / diag
        bare = sample_clip(original.skeleton, plain[name], [t])  # no morph weights
        e_l = np.linalg.norm(lbs_pose(original, bare) - truth, axis=1) / diag
        sq_bake += float(np.sum(e_b**2))
        sq_lbs += float(np.sum(e_l**2))
        rms_b, rms_l = np.sqrt(np.mean(e_b**2)), np.sqrt(np.mean(e_l**2))
        harmed += int(rms_b > HARM * rms_l or e_b.max() > HARM * e_l.max())
    return {"ratio": float(np.sqrt(sq_bake / max(sq_lbs, 1e-300))), "harmed": harmed}


def set_fields(text: str, section: str, fields: dict[str, str]) -> str:
    for key, value in fields.items():
        pattern = rf"(?m)^(  {key}: ).*$"
        block = text.split(f"\n{section}:\n", 1)
        if len(block) == 2 and re.search(pattern, block[1].split("\n\n")[0]):
            text = (
                block[0] + f"\n{section}:\n" + re.sub(pattern, rf"\g<1>{value}", block[1], count=1)
            )
        else:
            text = text.replace(f"\n{section}:\n", f"\n{section}:\n  {key}: {value}\n", 1)
    return text


def bake(base: str, solver: dict[str, str], output: dict[str, str], name: str) -> dict:
    paths = mc.write_case(OUT)
    text = set_fields(paths[base].read_text(), "solver", solver)
    text = set_fields(text, "output", output)
    spec = OUT / f"q_{name}.yaml"
    spec.write_text(text)
    out, report = OUT / f"q_{name}.glb", OUT / f"q_{name}.json"
    t0 = time.perf_counter()
    run = subprocess.run(
        [str(EXE), "bake", str(paths["glb"]), str(spec), "-o", str(out), "--report", str(report)],
        capture_output=True,
        text=True,
        check=False,
    )
    wall = time.perf_counter() - t0
    result: dict = {"name": name, "rc": run.returncode, "wall": wall}
    if report.exists():
        r = json.loads(report.read_text())
        result.update(tolerance=r["tolerance"], targets=r["totals"]["targets_added"])
        result["warnings"] = len(r["warnings"])
    if run.returncode != 0:
        result["error"] = run.stderr.strip().splitlines()[-1][:300]
        return result
    original, baked = load_rig(paths["glb"]), load_rig(out)
    for label, poses in pose_sets(original).items():
        result[label] = errors(original, baked, poses)
    return result


def _pairs(items: list[str]) -> dict[str, str]:
    return dict(i.split("=", 1) for i in items)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="psd", choices=["psd", "wpsd", "gaussian"])
    parser.add_argument("--solver", nargs="*", default=[], help="solver fields K=V")
    parser.add_argument("--output", nargs="*", default=[], help="output fields K=V")
    parser.add_argument("--name", default=None)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    solver, output = _pairs(args.solver), _pairs(args.output)
    name = args.name or "_".join([args.base, *(f"{k}{v}" for k, v in {**solver, **output}.items())])
    r = bake(args.base, solver, output, re.sub(r"[^\w.-]", "", name))
    line = f"{r['name']}: exit {r['rc']}, {r['wall']:.1f} s"
    if "tolerance" in r:
        line += f", tolerance {r['tolerance']:.3g}, {r['targets']} targets"
        line += f", {r['warnings']} warnings"
    for label in ("examples", "held-out", "far"):
        if label in r:
            line += f"; {label} {r[label]['ratio']:.3f}x (harmed {r[label]['harmed']})"
    print(line + (f"; {r['error']}" if "error" in r else ""), flush=True)
    if args.json:
        args.json.write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
