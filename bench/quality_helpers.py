"""Helper-joint bake (output.encoding: joints) against the truth, LBS and the morph bake.

`python -m bench.quality_helpers [--quick]` (`make quality-helpers`). For each rig:

- **Fox, CesiumMan** (Khronos samples in ../shared/gltf-samples; skipped when absent): the
  truth is dual-quaternion skinning (fixtures/truth.py, no bulge). Examples are the even
  keyframes of the clips (sculpt = the truth there; a looping clip's last key, equal to
  its first, is left out), controls: every skin joint (rotvec), WPSD (with PSD and these
  controls the exact morph bake itself reaches only 0.59x LBS on the Fox: the helpers
  cannot beat the corrective they approximate; `--solver '{"method": "psd"}'`).
  Held-out poses are the odd keyframes, which no sculpt saw.
- **elbow, shoulder, finger** (procedural fixtures, `make fixtures`): the fixtures' own PSD
  specs and sculpts (DQS + crease bulge); held-out poses are the clip's keyframes and the
  midpoints between them, minus the example poses.

Each rig is baked twice with `bake_file`: `morph_targets` (exact PSD) and `joints` with
K helpers (K in the sweep; <= 8 influences per vertex). The baked files are read back and
posed at the held-out times (`pose_mesh_frames`), so what is measured is what a file
plays. Errors: vertex distance relative to the bind-pose bounding-box diagonal, RMS over
all vertices and held-out poses, and the max; "x LBS" divides by LBS alone's RMS. Bake
seconds are this process's CPU seconds for `bake_file` (BLAS pinned to one thread by the
bake, so CPU ~ wall without the other jobs' contention of a shared machine).

Writes bench/out/quality_helpers/results.json and tables.md, and the plot
bench/plots/error_vs_helpers.png (held-out RMS / LBS against K per rig).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

from fixtures.sculpts import TABLES
from fixtures.truth import lbs_pose, load_rig, truth_pose
from psdbake.bake.pipeline import bake_file
from psdbake.rig.clips import sample_clip
from psdbake.rig.evaluate import pose_mesh_frames

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality_helpers"
PLOTS = ROOT / "bench" / "plots"
SAMPLES = ROOT.parent / "shared" / "gltf-samples"
SWEEP = (1, 2, 4, 8, 16)
GOAL_K, GOAL_RATIO = 16, 0.5


def _sample_case(
    name: str, path: Path, folder: Path, method: str, example_clips: tuple[str, ...] = ()
) -> dict:
    """Examples at the even keyframes of every clip (DQS sculpts); held out: the odd ones.
    ``example_clips``: only these clips give examples; every key of the others is a far
    pose (the case's ``far``: a motion no example came from)."""
    rig = load_rig(path)
    folder.mkdir(parents=True, exist_ok=True)
    examples, held, far = [], [], []
    for clip in rig.clips:
        keys = clip.keyframe_times()
        if example_clips and clip.name not in example_clips:
            far += [(clip.index, float(t)) for t in keys]
            continue
        for i, t in enumerate(keys):
            if i == len(keys) - 1 and i > 0:
                continue  # a looping clip ends where it starts: a duplicate example pose
            if i % 2:
                held.append((clip.index, float(t)))
                continue
            pose = sample_clip(rig.skeleton, clip, np.array([t]))
            sculpt = folder / f"{clip.index}_{i}.npy"
            np.save(sculpt, truth_pose(rig, pose).astype(np.float32))
            examples.append(
                {
                    "name": f"c{clip.index}_k{i}",
                    "pose": {"animation": clip.index, "time": float(t)},
                    "sculpt": str(sculpt),
                }
            )
    spec = {
        "psdbake": 1,
        "mesh": 0,
        "solver": {"method": method},
        "controls": "all",
        "examples": examples,
    }
    # WPSD's low-rank basis needs more than the default 64 targets on CesiumMan
    output = {"max_targets": 256} if method == "wpsd" else {}
    return {
        "name": f"{name}{'-' + '+'.join(example_clips) if example_clips else ''} {method.upper()}",
        "glb": path,
        "spec": spec,
        "held": held,
        "far": far,
        "bulges": (),
        "output": output,
    }


def _fixture_case(name: str) -> dict:
    folder = ROOT / "fixtures" / name
    spec = yaml.safe_load((folder / f"{name}.psd.yaml").read_text())
    for e in spec["examples"]:
        if "sculpt" in e:
            e["sculpt"] = str(folder / e["sculpt"])
    rig = load_rig(folder / f"{name}.glb")
    example_times = {(e["pose"].get("animation"), e["pose"].get("time")) for e in spec["examples"]}
    held = []
    for clip in rig.clips:
        keys = clip.keyframe_times()
        times = np.unique(np.concatenate([keys, 0.5 * (keys[1:] + keys[:-1])]))
        held += [
            (clip.index, float(t))
            for t in times
            if (clip.name, float(t)) not in example_times and t > 0
        ]
    return {
        "name": name,
        "glb": folder / f"{name}.glb",
        "spec": spec,
        "held": held,
        "bulges": TABLES[name].bulges,
    }


def _poses(rig, held: list[tuple[int, float]]):
    for clip_index, t in held:
        clip = next(c for c in rig.clips if c.index == clip_index)
        yield sample_clip(rig.skeleton, clip, np.array([t]))


def _played(glb: Path, held) -> np.ndarray:
    """(P, V, 3) what the baked file plays at the held-out times."""
    rig = load_rig(glb)
    return np.stack(
        [
            pose_mesh_frames(rig.mesh, rig.skeleton, rig.skin, p, rig.mesh_node)[0]
            for p in _poses(rig, held)
        ]
    )


def _far_ratio(case: dict, rig, glb: Path) -> dict:
    """Far poses (``case["far"]``): RMS / LBS's over them, and how many poses the bake
    harms (RMS or max error more than 5% above LBS's); {} without far poses."""
    if not case.get("far"):
        return {}
    truth = np.stack([truth_pose(rig, p, case["bulges"]) for p in _poses(rig, case["far"])])
    lbs = np.linalg.norm(
        np.stack([lbs_pose(rig, p) for p in _poses(rig, case["far"])]) - truth, axis=2
    )
    err = np.linalg.norm(_played(glb, case["far"]) - truth, axis=2)
    rms_p, lbs_p = np.sqrt(np.mean(err**2, axis=1)), np.sqrt(np.mean(lbs**2, axis=1))
    harmed = (rms_p > 1.05 * lbs_p) | (err.max(axis=1) > 1.05 * lbs.max(axis=1))
    return {
        "far": float(np.sqrt(np.mean(err**2)) / np.sqrt(np.mean(lbs**2))),
        "far_harmed": int(harmed.sum()),
        "far_poses": len(case["far"]),
    }


def _stats(err: np.ndarray, diag: float) -> tuple[float, float]:
    return float(np.sqrt(np.mean(err**2)) / diag), float(err.max() / diag)


def _bake(case: dict, output: dict, folder: Path, tag: str) -> tuple[Path, dict]:
    spec = dict(case["spec"], output={**case.get("output", {}), **output})
    spec_path = folder / f"{tag}.yaml"
    spec_path.write_text(yaml.safe_dump(spec, sort_keys=False))
    out = folder / f"{tag}.glb"
    report = bake_file(case["glb"], spec_path, out, force=True).to_json()
    return out, report


def run_case(case: dict, sweep: tuple[int, ...]) -> list[dict]:
    folder = OUT / case["name"].replace(" ", "_")
    folder.mkdir(parents=True, exist_ok=True)
    rig = load_rig(case["glb"])
    diag = rig.bbox_diagonal()
    truth = np.stack([truth_pose(rig, p, case["bulges"]) for p in _poses(rig, case["held"])])
    lbs = np.stack([lbs_pose(rig, p) for p in _poses(rig, case["held"])])
    lbs_rms, lbs_max = _stats(np.linalg.norm(lbs - truth, axis=2), diag)
    rows = []
    t0 = time.process_time()
    glb, rep = _bake(case, {"encoding": "morph_targets"}, folder, "morph")
    morph_s = time.process_time() - t0
    err = np.linalg.norm(_played(glb, case["held"]) - truth, axis=2)
    rms, mx = _stats(err, diag)
    base = {"rig": case["name"], "held_out": len(case["held"]), "lbs_rms": lbs_rms}
    base["lbs_max"] = lbs_max
    rows.append(
        {
            **base,
            "encoding": "morph_targets",
            "helpers": 0,
            "rms": rms,
            "max": mx,
            "targets": rep["totals"]["targets_added"],
            "seconds": morph_s,
            "influences": None,
            **_far_ratio(case, rig, glb),
        }
    )
    for k in sweep:
        t0 = time.process_time()
        glb, rep = _bake(case, {"encoding": "joints", "helper_joints": k}, folder, f"joints_{k}")
        secs = time.process_time() - t0
        err = np.linalg.norm(_played(glb, case["held"]) - truth, axis=2)
        rms, mx = _stats(err, diag)
        clips = rep["helpers"]["clips"]
        rows.append(
            {
                **base,
                "encoding": "joints",
                "helpers": rep["helpers"]["count"],
                "rms": rms,
                "max": mx,
                "targets": rep["totals"]["targets_added"],
                "seconds": secs,
                "influences": rep["helpers"]["influences"],
                "vs_exact_max": max(c["max_error"] for c in clips) / diag,
                "vs_exact_rms": float(np.sqrt(np.mean([c["rms_error"] ** 2 for c in clips])))
                / diag,
                "live_rms": float(np.sqrt(np.mean([c["live_rms_error"] ** 2 for c in clips])))
                / diag,
                "x_morph_seconds": secs / morph_s,
                **_far_ratio(case, rig, glb),
            }
        )
        far = rows[-1]
        print(
            f"{case['name']:10s} K={k:2d} held RMS {rms:.3e} ({rms / lbs_rms:.3f}x LBS) "
            + (f"far {far['far']:.3f}x LBS ({far['far_harmed']} of {far['far_poses']} harmed) "
               if "far" in far else "")
            + f"{secs:.1f}s ({secs / morph_s:.1f}x morph)",
            flush=True,
        )  # fmt: skip
    return rows


def tables(rows: list[dict]) -> str:
    out = [
        "| rig | held-out poses | LBS RMS | morph (exact PSD) RMS | K | influences | helpers RMS "
        "| x LBS | helpers max | vs exact max / RMS | live RMS | bake CPU s (x morph) "
        "| far x LBS: morph / helpers (harmed) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|---|---|",
    ]
    for rig in dict.fromkeys(r["rig"] for r in rows):
        morph = next(r for r in rows if r["rig"] == rig and r["encoding"] == "morph_targets")
        for r in (r for r in rows if r["rig"] == rig and r["encoding"] == "joints"):
            out.append(
                f"| {rig} | {r['held_out']} | {r['lbs_rms']:.2e} | {morph['rms']:.2e} "
                f"({morph['rms'] / r['lbs_rms']:.2f}x) | {r['helpers']} | {r['influences']} | "
                f"{r['rms']:.2e} | **{r['rms'] / r['lbs_rms']:.2f}** | {r['max']:.2e} | "
                f"{r['vs_exact_max']:.2e} / {r['vs_exact_rms']:.2e} | {r['live_rms']:.2e} | "
                f"{r['seconds']:.1f} ({r['x_morph_seconds']:.1f}x) | "
                + (
                    f"{morph['far']:.3f} ({morph['far_harmed']}) / {r['far']:.3f} "
                    f"({r['far_harmed']}) of {r['far_poses']} |"
                    if "far" in r
                    else "- |"
                )
            )
    return "\n".join(out) + "\n"


def plot(rows: list[dict]) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib missing: no plot")
        return None
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for rig in dict.fromkeys(r["rig"] for r in rows):
        pts = [
            (r["helpers"], r["rms"] / r["lbs_rms"])
            for r in rows
            if r["rig"] == rig and r["encoding"] == "joints"
        ]
        morph = next(r for r in rows if r["rig"] == rig and r["encoding"] == "morph_targets")
        line = ax.plot(*zip(*pts, strict=True), marker="o", label=rig)[0]
        ax.axhline(morph["rms"] / morph["lbs_rms"], color=line.get_color(), ls=":", lw=1)
    ax.axhline(GOAL_RATIO, color="k", ls="--", lw=1, label="goal 0.5x LBS")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("helper joints K")
    ax.set_ylabel("held-out RMS / LBS RMS")
    ax.set_title("Helper-joint bake vs truth (dotted: exact morph-target bake)")
    ax.legend(fontsize=8)
    PLOTS.mkdir(parents=True, exist_ok=True)
    path = PLOTS / "error_vs_helpers.png"
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="elbow only, K in 2, 8")
    parser.add_argument("--rigs", nargs="*", help="only these rigs (names as in the table)")
    parser.add_argument("--helpers", nargs="*", type=int, help="helper counts to sweep")
    args = parser.parse_args(argv)
    cases = [_fixture_case("elbow")]
    sweep = (2, 8) if args.quick else SWEEP
    if not args.quick:
        cases += [_fixture_case("shoulder"), _fixture_case("finger")]
        for name, rel in (
            ("Fox", "Fox/glTF-Binary/Fox.glb"),
            ("CesiumMan", "CesiumMan/glTF-Binary/CesiumMan.glb"),
        ):
            if (SAMPLES / rel).exists():
                for method in ("wpsd", "psd"):
                    cases.insert(0, _sample_case(name, SAMPLES / rel, OUT / name, method))
                if name == "Fox":  # its gait examples, and Survey: a far clip (issue 26)
                    gait = ("Walk", "Run")
                    cases.insert(
                        0, _sample_case(name, SAMPLES / rel, OUT / "Fox-gait", "wpsd", gait)
                    )
            else:
                print(f"{SAMPLES / rel} absent: {name} skipped")
    if args.rigs:
        cases = [c for c in cases if c["name"] in args.rigs]
    sweep = tuple(args.helpers) if args.helpers else sweep
    rows = [row for case in cases for row in run_case(case, sweep)]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "results.json").write_text(json.dumps(rows, indent=1, default=str))
    (OUT / "tables.md").write_text(tables(rows))
    print(tables(rows))
    if not (args.quick or args.rigs or args.helpers):  # the plot shows the full sweep only
        print(plot(rows))


if __name__ == "__main__":
    main()
