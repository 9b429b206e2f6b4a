"""End-to-end bake benchmark: ``psdbake bake`` against the I/O floor, plus a scaling table.

Not a test. ``python -m bench.bench_bake [--quick] [--repeat N] [--profile] [--json F]
[--no-wpsd] [--no-scaling] [--big] [--baseline DIR]``; ``main()`` is what ``bench/run.py`` calls.

**Rig** (issue 11): the random-pose chain tube of :mod:`fixtures.chain`, 500,250 vertices
in two primitives, 3 joints, 32 examples at random poses (float32 ``.npy`` sculpts), two
10 s clips keyed at 30 fps, ``kernel: gaussian``; written once into
``bench/out/chain_<V>_<N>/`` (regenerated when the generator's sources change).
``--big`` adds the older 25-joint rig of ``bench/make_big_rig.py``.

Every measured run is its own subprocess, timed from outside with ``os.wait4`` (that
child's own wall, CPU = user + system of all its threads, and peak RSS):

- ``floor``: pygltflib ``GLTF2.load`` of the input, ``np.load`` of every sculpt, then
  ``GLTF2.load`` and ``.save`` of the bake's output (the issue's floor: what reading and
  writing the data costs with no bake at all);
- ``psd`` / ``wpsd``: ``python -m psdbake bake IN SPEC -o OUT --report R --quiet`` (the
  real CLI: interpreter start and imports included). Stage seconds from the report.

Both children, the floor and the bake, run from one interpreter start each, and read
compiled ``.pyc`` files (``PYCACHE``; ``--no-pyc``: as the environment has it, which under
PYTHONDONTWRITEBYTECODE compiles an editable psdbake's sources on every run, while the
floor's pygltflib is compiled in site-packages). The ratio is bake wall / floor wall of
the same case, measured in the same run. ``--character-only`` runs the issue-26 case alone.
``--profile`` runs the 500k PSD bake once more under cProfile (top functions to
``bench/out/profile_psd.txt``; worker threads are not seen by cProfile).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BENCH = Path(__file__).resolve().parent

OUT = BENCH / "out"
MAIN = (500_250, 32)  # vertices, examples of the headline case
SCALING = [(50_000, 32), (200_000, 32), (500_250, 32), (200_000, 8), (200_000, 128)]
QUICK_MAIN = (10_050, 8)
QUICK_SCALING = [(10_050, 8), (20_000, 8), (10_050, 16)]
SOURCES = ("fixtures/chain.py", "fixtures/rigs.py", "fixtures/truth.py")


# ---------------------------------------------------------------------------------------
# cases
# ---------------------------------------------------------------------------------------


def chain_case(vertices: int, examples: int, *, clip_seconds: float = 10.0) -> dict[str, Path]:
    """The chain tube at this size (generated once; a stamp names its sources' hash)."""
    folder = OUT / f"chain_{vertices}_{examples}_{clip_seconds:g}s"
    digest = hashlib.sha256()
    for name in SOURCES:
        digest.update((ROOT / name).read_bytes())
    stamp = folder / "stamp.txt"
    paths = {
        "glb": folder / "chain.glb",
        "psd": folder / "psd.yaml",
        "wpsd": folder / "wpsd.yaml",
        "sculpts": folder / "sculpts",
    }
    if not (stamp.exists() and stamp.read_text() == digest.hexdigest()):
        # In a child: a child's ru_maxrss counts the memory of the process it was forked
        # from, so the bench itself must stay small.
        code = (
            "import sys; from pathlib import Path; "
            "from fixtures.chain import ChainCase, write_case; "
            "write_case(Path(sys.argv[2]), ChainCase(vertices=int(sys.argv[3]), primitives=2, "
            "examples=int(sys.argv[4]), clip_seconds=float(sys.argv[5])), kernel='gaussian')"
        )
        args = [str(ROOT), str(folder), str(vertices), str(examples), str(clip_seconds)]
        subprocess.run([sys.executable, "-c", code, *args], check=True, cwd=ROOT)
        stamp.write_text(digest.hexdigest())
    return paths


def big_case(quick: bool) -> dict[str, Path]:
    from bench import make_big_rig

    size = make_big_rig.QUICK if quick else make_big_rig.FULL
    paths = make_big_rig.write_case(OUT / ("big_quick" if quick else "big"), size)
    return {**paths, "sculpts": paths["glb"].parent / "sculpts"}


def character_case() -> dict[str, Path]:
    """The production character of :mod:`bench.make_character` (issue 26): 67 joints,
    about 16k vertices, 7 clips, 17 examples; its goal is a PSD bake within
    CHARACTER_GOAL of the floor."""
    from bench import make_character

    paths = make_character.write_case(OUT / "character")
    return {**paths, "sculpts": paths["glb"].parent / "sculpts"}


#: issue 26: the character's PSD bake at most this share of the floor's wall time
CHARACTER_GOAL = 0.3
CHARACTER_REPEAT = 3


# ---------------------------------------------------------------------------------------
# measured runs
# ---------------------------------------------------------------------------------------


#: the children read compiled .pyc files from here, as an installed psdbake has them (an
#: editable install under PYTHONDONTWRITEBYTECODE compiles its ~150 modules on every run:
#: 0.3-0.55 s of CPU the floor's pygltflib, compiled in site-packages, never pays); ``--no-pyc``
#: measures that way instead
PYCACHE = OUT / "pycache"
USE_PYC = True


def child_env() -> dict[str, str]:
    if not USE_PYC:
        return dict(os.environ)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPYCACHEPREFIX": str(PYCACHE)}


def measure(cmd: list[str], timeout: float) -> dict[str, Any]:
    """Run ``cmd`` as a child; wall, CPU (user + sys) and peak RSS of that child only."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, cwd=ROOT, env=child_env())
        deadline = t0 + timeout
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
                os.wait4(proc.pid, 0)
                return dict(error=f"timeout after {timeout:.0f} s")
            time.sleep(0.01)
        wall = time.perf_counter() - t0
        rc = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        result = dict(
            wall=wall,
            cpu=usage.ru_utime + usage.ru_stime,
            user=usage.ru_utime,
            sys=usage.ru_stime,
            maxrss_mb=usage.ru_maxrss / 1024.0,
            rc=rc,
            stdout=out.read().decode(errors="replace"),
            stderr=err.read().decode(errors="replace"),
        )
    if rc != 0:
        lines = result["stderr"].strip().splitlines()
        result["error"] = f"exit {rc}: {lines[-1] if lines else ''}"
    return result


def floor_child(src: Path, sculpts: Path, baked: Path, dst: Path) -> None:
    """The floor, in the child: pygltflib load of the input, every sculpt read, pygltflib
    load + save of the baked output; nothing else."""
    t0 = time.perf_counter()
    import numpy as np
    from pygltflib import GLTF2

    t1 = time.perf_counter()
    GLTF2.load(str(src))
    t2 = time.perf_counter()
    total = 0.0
    for f in sorted(sculpts.glob("*.npy")):
        total += float(np.load(f)[0, 0])  # read whole, as a bake must
    t3 = time.perf_counter()
    out = GLTF2.load(str(baked))
    t4 = time.perf_counter()
    out.save(str(dst))
    t5 = time.perf_counter()
    stages = dict(
        imports=t1 - t0, load_input=t2 - t1, sculpts=t3 - t2, load_output=t4 - t3, save=t5 - t4
    )
    print(json.dumps(stages))


def run_floor(paths: dict[str, Path], baked: Path, timeout: float) -> dict[str, Any]:
    dst = baked.with_name("floor_out.glb")
    cmd = [sys.executable, str(Path(__file__).resolve()), "--floor"]
    r = measure([*cmd, str(paths["glb"]), str(paths["sculpts"]), str(baked), str(dst)], timeout)
    if "error" not in r:
        r["stages"] = json.loads(r["stdout"].strip().splitlines()[-1])
    dst.unlink(missing_ok=True)
    return r


def bake_cmd(paths: dict[str, Path], method: str) -> tuple[list[str], Path, Path]:
    folder = paths["glb"].parent
    out, report = folder / f"baked_{method}.glb", folder / f"report_{method}.json"
    spec = paths[method]
    if method == "wpsd":
        # Gaussian WPSD loses example ex_27 on the 500k tube (issue 12's check, exit 1):
        # accepted here so that the bench measures the bake; the report keeps the warning
        spec = folder / "wpsd_bench.yaml"
        spec.write_text(
            paths["wpsd"].read_text() + "output:\n  lost_correctives: warn\n", encoding="utf-8"
        )
    cmd = [sys.executable, "-m", "psdbake", "bake", str(paths["glb"]), str(spec)]
    return [*cmd, "-o", str(out), "--report", str(report), "--quiet"], out, report


def run_bake(
    paths: dict[str, Path], method: str, timeout: float, baseline: Path | None = None
) -> dict[str, Any]:
    """One bake; with ``baseline`` (a source tree of other psdbake code, first on
    PYTHONPATH) that code's bake, its output kept as ``baked_<method>_baseline.glb``."""
    cmd, out, report_path = bake_cmd(paths, method)
    report_path.unlink(missing_ok=True)
    if baseline is not None:  # (-m would put the worktree's psdbake first on sys.path)
        start = f"import sys; sys.path.insert(0, {str(baseline)!r}); sys.argv[0] = 'psdbake'; "
        # that tree's own entry point, whichever module python -m psdbake runs there
        cmd = [cmd[0], "-c", start + "from psdbake.__main__ import main; main()", *cmd[3:]]
    r = measure(cmd, timeout)
    if "error" in r:
        return r
    if baseline is not None:
        out = out.replace(out.with_name(out.stem + "_baseline.glb"))
    report = json.loads(report_path.read_text())
    totals = report["totals"]
    r.update(
        stages=totals["seconds"],
        output=str(out),
        output_bytes=out.stat().st_size,
        targets=totals["targets_added"],
        max_bake_error=totals["max_bake_error"],
        encoding_error=totals["encoding_error"],
        tolerance=report["tolerance"],
        vertices=report["vertices"],
        samples=sum(c["samples"] for c in report["clips"]),
        keys=sum(c["keys"] for c in report["clips"]),
        sha256=_sha256(out),
    )
    return r


def _sha256(path: Path) -> str:
    """Streamed: reading a 238 MB output whole would grow this process, and a child's
    ru_maxrss starts from its parent's size at the fork."""
    digest = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def profile_bake(paths: dict[str, Path], method: str, top: int = 30) -> Path:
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


def run_case(
    paths: dict[str, Path],
    methods: list[str],
    repeat: int,
    timeout: float,
    baseline: Path | None = None,
) -> dict[str, Any]:
    """Bakes first (the floor needs their output), then the floor, ``repeat`` times; with
    ``baseline``, that code's PSD bake (case ``psd_baseline``) right before this code's."""
    cases = [("psd_baseline", "psd")] if baseline is not None and "psd" in methods else []
    cases += [(m, m) for m in methods]
    runs: dict[str, list[dict[str, Any]]] = {c: [] for c, _ in [*cases, ("floor", "")]}
    for i in range(repeat):
        for case, method in cases:
            r = run_bake(paths, method, timeout, baseline if case == "psd_baseline" else None)
            runs[case].append(r)
            _progress(paths, case, i, repeat, r)
        baked = next((r["output"] for m in methods for r in runs[m][-1:] if "output" in r), None)
        if baked is None:
            runs["floor"].append(dict(error="no bake output to load and save"))
            continue
        r = run_floor(paths, Path(baked), timeout)
        runs["floor"].append(r)
        _progress(paths, "floor", i, repeat, r)
    return {k: _median(v) for k, v in runs.items()}


def _progress(paths, case: str, i: int, repeat: int, r: dict[str, Any]) -> None:
    what = (
        r["error"]
        if "error" in r
        else f"wall {r['wall']:.2f} s, CPU {r['cpu']:.2f} s, peak RSS {r['maxrss_mb']:.0f} MB"
    )
    print(f"  {paths['glb'].parent.name} run {i + 1}/{repeat} {case:5s}: {what}", flush=True)


def _median(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if "error" not in r]
    if not ok:
        return runs[-1]
    out = dict(ok[-1])
    for key in ("wall", "cpu", "user", "sys", "maxrss_mb"):
        out[key] = statistics.median(r[key] for r in ok)
    out["stages"] = {k: statistics.median(r["stages"][k] for r in ok) for k in ok[-1]["stages"]}
    out["walls"] = [r["wall"] for r in ok]
    return out


def run_character(repeat: int, timeout: float, baseline: Path | None = None) -> dict[str, Any]:
    """The character case (issue 26) against its floor, median of at least
    CHARACTER_REPEAT runs, printed with its goal; with ``baseline``, that code's bake
    (``psd_baseline``) alternating with this code's."""
    from bench.bake_tables import main_table, stage_table

    repeat = max(repeat, CHARACTER_REPEAT)
    paths = character_case()
    for tree in [None] if baseline is None else [None, baseline]:  # warm-ups: .pyc written
        run_bake(paths, "psd", timeout, tree)
    result = run_case(paths, ["psd"], repeat, timeout, baseline)
    pyc = "compiled .pyc" if USE_PYC else "sources compiled on every run (--no-pyc)"
    print(
        f"\ncharacter case (67 joints, 7 clips, 17 examples; goal <= {CHARACTER_GOAL}x "
        f"the floor, median of {repeat}; {pyc}):\n"
        + main_table(result, {"psd": CHARACTER_GOAL})
        + "\n\n"
        + stage_table(result),
        flush=True,
    )
    return result


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (a smoke run)")
    parser.add_argument("--repeat", type=int, default=1, help="runs per case (median)")
    parser.add_argument("--no-wpsd", action="store_true", help="skip the WPSD bake")
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling table")
    parser.add_argument("--big", action="store_true", help="also the 25-joint make_big_rig case")
    parser.add_argument(
        "--no-character", action="store_true", help="skip the 67-joint character (issue 26)"
    )
    parser.add_argument("--profile", action="store_true", help="cProfile the PSD bake once")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per run")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument(
        "--baseline",
        type=Path,
        help="a source tree of other psdbake code (git archive REV | tar -x -C DIR): its "
        "500k PSD bake (with --character-only: the character's) runs right before this "
        "code's, same sitting, outputs compared",
    )
    parser.add_argument(
        "--no-pyc",
        action="store_true",
        help="children as the environment has them (PYTHONDONTWRITEBYTECODE kept: an "
        "editable psdbake compiles its sources on every run)",
    )
    parser.add_argument(
        "--character-only", action="store_true", help="only the 67-joint character case"
    )
    parser.add_argument("--floor", nargs=4, type=Path, help=argparse.SUPPRESS)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.floor:
        floor_child(*args.floor)
        return 0
    global USE_PYC
    USE_PYC = not args.no_pyc
    if args.character_only:
        character = run_character(args.repeat, args.timeout, args.baseline)
        return 1 if "error" in character.get("psd", {}) else 0
    # here, not at the top: the floor child runs this file as a script and imports nothing more
    from bench.bake_tables import details, machine, main_table, scaling_table, stage_table

    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()), flush=True)
    main_size = QUICK_MAIN if args.quick else MAIN
    seconds = 2.0 if args.quick else 10.0
    t0 = time.perf_counter()
    paths = chain_case(*main_size, clip_seconds=seconds)
    print(
        f"rig: {paths['glb']} ({paths['glb'].stat().st_size / 1e6:.1f} MB, "
        f"ready in {time.perf_counter() - t0:.1f} s)",
        flush=True,
    )
    methods = ["psd"] if args.no_wpsd else ["psd", "wpsd"]
    results: dict[str, Any] = {
        "main": run_case(paths, methods, args.repeat, args.timeout, args.baseline)
    }
    print("\n" + main_table(results["main"]) + "\n\n" + stage_table(results["main"]))
    print("\n" + details(results["main"]), flush=True)
    if args.profile:
        print(f"profile: {profile_bake(paths, 'psd')}", flush=True)
    rows = []
    if not args.no_scaling:
        for v, n in QUICK_SCALING if args.quick else SCALING:
            if (v, n) == main_size:
                rows.append((v, n, results["main"]))
                continue
            rows.append(
                (v, n, run_case(chain_case(v, n, clip_seconds=seconds), ["psd"], 1, args.timeout))
            )
        results["scaling"] = [{"vertices": v, "examples": n, **res} for v, n, res in rows]
        print("\n" + scaling_table(rows), flush=True)
    if not args.no_character:
        results["character"] = run_character(args.repeat, args.timeout)
    if args.big:
        results["big"] = run_case(big_case(args.quick), methods, args.repeat, args.timeout)
        print("\nmake_big_rig case:\n" + main_table(results["big"]), flush=True)
    results["machine"] = {**info, "loadavg_end": os.getloadavg()}
    print(f"\nload average at start {info['loadavg']}, at end {os.getloadavg()}")
    if args.json:

        def clean(x: Any) -> Any:
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items() if k not in ("stdout", "stderr")}
            return [clean(v) for v in x] if isinstance(x, list) else x

        args.json.write_text(json.dumps(clean(results), indent=2, default=str))
    failed = "error" in results["main"].get("psd", {})
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
