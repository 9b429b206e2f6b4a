"""End-to-end bake benchmark: ``psdbake bake`` (PSD and WPSD) against the pygltflib floor.

Not a test. ``python bench/bench_bake.py [--quick] [--repeat N] [--profile]``; ``main()`` is
what ``bench/run.py`` calls. The input is the synthetic large rig of
``bench/make_big_rig.py`` (500k vertices in two primitives, 25 joints, two 10 s clips keyed
at 30 fps, 32 examples with sculpts, 8 rotation controls), generated once into
``bench/out/big/`` (regenerated when its parameters or the generator change).

Every measured run is its own subprocess, timed from outside with ``os.wait4`` (that
child's own rusage, nothing else):

- ``floor``: ``pygltflib.GLTF2.load(big.glb)`` then ``.save(out.glb)`` and nothing else;
- ``psd`` / ``wpsd``: ``python -m psdbake bake big.glb {psd,wpsd}.yaml -o out.glb
  --report r.json --quiet`` (the real CLI, interpreter start and imports included).

Reported per run: wall seconds, CPU seconds (user + system of the child, all threads),
peak RSS (the child's ``ru_maxrss``), the per-stage seconds from psdbake's report (or the
floor's own load/save split), and the ratio of the bake's wall time to the floor's. With
``--repeat N`` every case runs N times interleaved and the median is reported.
``--profile`` also runs each bake once under cProfile and writes the top functions to
``bench/out/profile_<method>.txt``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BENCH = Path(__file__).resolve().parent
for p in (str(ROOT), str(BENCH)):
    if p not in sys.path:
        sys.path.insert(0, p)

import make_big_rig  # noqa: E402

OUT = BENCH / "out"
GOALS = {"psd": 2.0, "wpsd": 5.0}  # issue 4 item 11: bake wall / floor wall


# ---------------------------------------------------------------------------------------
# measured runs
# ---------------------------------------------------------------------------------------


def measure(cmd: list[str], timeout: float) -> dict[str, Any]:
    """Run ``cmd`` as a child; wall, CPU (user + sys) and peak RSS of that child only."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=ROOT)
        deadline = t0 + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                _, status, usage = os.wait4(proc.pid, 0)
                proc.returncode = -9
                return dict(error=f"timeout after {timeout:.0f} s")
            time.sleep(0.01)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        result = dict(
            wall=wall,
            cpu=usage.ru_utime + usage.ru_stime,
            user=usage.ru_utime,
            sys=usage.ru_stime,
            maxrss_mb=usage.ru_maxrss / 1024.0,
            rc=proc.returncode,
            stdout=out.read().decode(errors="replace"),
            stderr=err.read().decode(errors="replace"),
        )
    if result["rc"] != 0:
        lines = result["stderr"].strip().splitlines()
        result["error"] = f"exit {result['rc']}: {lines[-1] if lines else ''}"
    return result


def floor_child(src: Path, dst: Path) -> None:
    """The floor, in the child: pygltflib load + save of the same file, nothing else."""
    t0 = time.perf_counter()
    from pygltflib import GLTF2

    t1 = time.perf_counter()
    gltf = GLTF2.load(str(src))
    t2 = time.perf_counter()
    gltf.save(str(dst))
    t3 = time.perf_counter()
    print(json.dumps({"import": t1 - t0, "load": t2 - t1, "save": t3 - t2}))


def run_floor(paths: dict[str, Path], timeout: float) -> dict[str, Any]:
    dst = paths["glb"].with_name("floor_out.glb")
    r = measure(
        [sys.executable, str(Path(__file__).resolve()), "--floor", str(paths["glb"]), str(dst)],
        timeout,
    )
    if "error" not in r:
        r["stages"] = json.loads(r["stdout"].strip().splitlines()[-1])
        r["output_bytes"] = dst.stat().st_size
    return r


def bake_cmd(paths: dict[str, Path], method: str) -> tuple[list[str], Path, Path]:
    out = paths["glb"].with_name(f"baked_{method}.glb")
    report = paths["glb"].with_name(f"report_{method}.json")
    return (
        [
            sys.executable,
            "-m",
            "psdbake",
            "bake",
            str(paths["glb"]),
            str(paths[method]),
            "-o",
            str(out),
            "--report",
            str(report),
            "--quiet",
        ],
        out,
        report,
    )


def run_bake(paths: dict[str, Path], method: str, timeout: float) -> dict[str, Any]:
    cmd, out, report_path = bake_cmd(paths, method)
    report_path.unlink(missing_ok=True)
    r = measure(cmd, timeout)
    if "error" in r:
        return r
    report = json.loads(report_path.read_text())
    totals = report["totals"]
    r.update(
        stages=totals["seconds"],
        output_bytes=out.stat().st_size,
        targets=totals["targets_added"],
        bytes_added=totals["bytes_added"],
        max_bake_error=totals["max_bake_error"],
        encoding_error=totals["encoding_error"],
        tolerance=report["tolerance"],
        vertices=report["vertices"],
        max_residual=max((e["residual"] for e in report["examples"]), default=0.0),
        touched=max((e["vertices_touched"] for e in report["examples"]), default=0),
        samples=sum(c["samples"] for c in report["clips"]),
        keys=sum(c["keys"] for c in report["clips"]),
        warnings=report["warnings"],
    )
    return r


def profile_bake(paths: dict[str, Path], method: str, top: int = 25) -> Path:
    """One bake under cProfile; the top functions by own and cumulative time to a file."""
    import pstats

    cmd, _, _ = bake_cmd(paths, method)
    prof = OUT / f"profile_{method}.prof"
    subprocess.run(
        [sys.executable, "-m", "cProfile", "-o", str(prof), *cmd[1:]],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    text = OUT / f"profile_{method}.txt"
    with text.open("w") as f:
        stats = pstats.Stats(str(prof), stream=f)
        stats.strip_dirs()
        f.write(f"# cProfile of: {' '.join(cmd[1:])}\n\n## by own time\n")
        stats.sort_stats("tottime").print_stats(top)
        f.write("\n## by cumulative time\n")
        stats.sort_stats("cumulative").print_stats(top)
    return text


# ---------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    """bench_core's machine description plus the pygltflib version (the floor's library)."""
    from bench_core import machine as core_machine

    try:
        gltf = version("pygltflib")
    except PackageNotFoundError:
        gltf = "?"
    return {**core_machine(), "pygltflib": gltf}


def _median(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if "error" not in r]
    if not ok:
        return runs[-1]
    out = dict(ok[-1])
    for key in ("wall", "cpu", "user", "sys", "maxrss_mb"):
        out[key] = statistics.median(r[key] for r in ok)
    out["stages"] = {k: statistics.median(r["stages"][k] for r in ok) for k in ok[-1]["stages"]}
    out["runs"] = len(ok)
    out["walls"] = [r["wall"] for r in ok]
    return out


def table(results: dict[str, dict[str, Any]]) -> str:
    floor = results["floor"]
    lines = [
        "| case | wall s | CPU s | peak RSS MB | x floor (wall) | goal | output MB |",
        "|---|---:|---:|---:|---:|---|---:|",
    ]
    for case in ("floor", "psd", "wpsd"):
        r = results.get(case)
        if r is None:
            continue
        if "error" in r:
            lines.append(f"| {case} | ({r['error']}) | | | | | |")
            continue
        ratio = r["wall"] / floor["wall"] if "wall" in floor else float("nan")
        goal = GOALS.get(case)
        verdict = "-" if goal is None else f"<= {goal:g}x: {'met' if ratio <= goal else 'NOT met'}"
        lines.append(
            f"| {case} | {r['wall']:.2f} | {r['cpu']:.2f} | {r['maxrss_mb']:.0f} | "
            f"{ratio:.2f} | {verdict} | {r['output_bytes'] / 1e6:.1f} |"
        )
    return "\n".join(lines)


def stage_table(results: dict[str, dict[str, Any]]) -> str:
    stages: list[str] = []
    for case in ("psd", "wpsd"):
        for k in results.get(case, {}).get("stages", {}):
            if k not in stages:
                stages.append(k)
    lines = [
        "| stage | " + " | ".join(c for c in ("psd", "wpsd") if c in results) + " |",
        "|---|" + "---:|" * sum(c in results for c in ("psd", "wpsd")),
    ]
    for k in [*stages, "sum of stages", "process (startup, imports, report)"]:
        row = []
        for case in ("psd", "wpsd"):
            r = results.get(case)
            if r is None:
                continue
            if "stages" not in r:
                row.append("-")
                continue
            total = sum(r["stages"].values())
            value = (
                total
                if k == "sum of stages"
                else r["wall"] - total
                if k.startswith("process")
                else r["stages"].get(k, 0.0)
            )
            row.append(f"{value:.2f}")
        lines.append(f"| {k} | " + " | ".join(row) + " |")
    return "\n".join(lines)


def details(results: dict[str, dict[str, Any]]) -> str:
    out = []
    f = results["floor"]
    if "stages" in f:
        s = f["stages"]
        out.append(
            f"floor (pygltflib {results['machine']['pygltflib']}): import "
            f"{s['import']:.2f} s, GLTF2.load {s['load']:.2f} s, save {s['save']:.2f} s "
            f"(in-process {s['load'] + s['save']:.2f} s)"
        )
    for case in ("psd", "wpsd"):
        r = results.get(case)
        if r is None or "error" in r:
            continue
        out.append(
            f"{case}: {r['vertices']:,} vertices, {r['targets']} targets, "
            f"{r['bytes_added'] / 1e6:.1f} MB added, {r['samples']} samples -> {r['keys']} keys, "
            f"max bake error {r['max_bake_error']:.3g} (encoding {r['encoding_error']:.3g}, "
            f"tolerance {r['tolerance']:.3g}), max example residual {r['max_residual']:.3g}, "
            f"up to {r['touched']:,} vertices touched per example, "
            f"{len(r['warnings'])} warning(s)"
        )
        out += [f"  warning: {w}" for w in r["warnings"]]
        if "walls" in r and len(r["walls"]) > 1:
            out.append(f"  walls: {', '.join(f'{w:.2f}' for w in r['walls'])}")
    if "walls" in f and len(f["walls"]) > 1:
        out.append(f"floor walls: {', '.join(f'{w:.2f}' for w in f['walls'])}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="20k vertices, 2 s clips (a smoke run)"
    )
    parser.add_argument("--repeat", type=int, default=1, help="runs per case (median)")
    parser.add_argument("--cases", default="floor,psd,wpsd", help=argparse.SUPPRESS)
    parser.add_argument(
        "--profile",
        action="store_true",
        help="also profile each bake once (cProfile, bench/out/profile_*.txt)",
    )
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--floor", nargs=2, type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.floor:
        floor_child(*args.floor)
        return 0
    size = make_big_rig.QUICK if args.quick else make_big_rig.FULL
    folder = OUT / ("big_quick" if args.quick else "big")
    t0 = time.perf_counter()
    paths = make_big_rig.write_case(folder, size)
    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()), flush=True)
    print(
        f"rig: {paths['glb']} ({paths['glb'].stat().st_size / 1e6:.1f} MB, "
        f"{size.vertices:,} vertices in 2 primitives, {len(make_big_rig.joint_names(size))} "
        f"joints, 2 clips x {size.clip_seconds:g} s at {size.fps:g} fps, "
        f"{len(make_big_rig.examples(size))} examples; ready in "
        f"{time.perf_counter() - t0:.1f} s)",
        flush=True,
    )
    cases = args.cases.split(",")
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c in cases}
    for i in range(args.repeat):
        for case in cases:
            r = (
                run_floor(paths, args.timeout)
                if case == "floor"
                else run_bake(paths, case, args.timeout)
            )
            runs[case].append(r)
            print(
                f"  run {i + 1}/{args.repeat} {case:5s}: "
                + (
                    r["error"]
                    if "error" in r
                    else f"wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s, "
                    f"peak RSS {r['maxrss_mb']:.0f} MB"
                ),
                flush=True,
            )
    results: dict[str, Any] = {c: _median(rs) for c, rs in runs.items()}
    results["machine"] = info
    results["size"] = size.__dict__ | {"rings": size.rings}
    print()
    print(table(results))
    print()
    print(stage_table(results))
    print()
    print(details(results))
    if args.profile:
        for method in ("psd", "wpsd"):
            if method in cases:
                print(f"profile: {profile_bake(paths, method)}", flush=True)
    if args.json:
        for r in results.values():
            if isinstance(r, dict):
                r.pop("stdout", None)
                r.pop("stderr", None)
        args.json.write_text(json.dumps(results, indent=2, default=str))
    failed = [c for c in cases if "error" in results[c]]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
