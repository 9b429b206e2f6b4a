"""Startup benchmark: wall time of the installed ``psdbake`` command on small inputs.

Not a test. ``python -m bench.startup [--runs N] [--imports]``. Each command below runs
``N`` times (default 15), the commands interleaved round-robin so that load from other
processes spreads over all of them; the table gives the median, minimum and maximum wall
seconds (process start to exit, output to /dev/null), the median CPU seconds (user +
system of the child and its threads: what the wall time would be on an idle core, less
sensitive to other load than the wall time) and the load average before and after. The
goal (issue 11) is a wall median under 0.3 s on a quiet machine for every row.

``--against TREE`` times the console script's entry on another psdbake source tree (say a
``git worktree`` of main) and on this one instead, interleaved in the same run, so that a
before/after ratio sees the same load. ``--imports`` adds, per command, the ten costliest
top-level packages under ``python -X importtime`` (the self times of a package's modules
summed, measured in one run, so noisy), and which of numpy, scipy, pydantic, rich, yaml,
pygltflib it imported.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
ROOT = BENCH.parent
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
SAMPLE = ROOT.parent / "shared" / "gltf-samples" / "RiggedSimple" / "glTF" / "RiggedSimple.gltf"
GOAL_SECONDS = 0.3
WATCHED = ("numpy", "scipy", "pydantic", "rich", "yaml", "pygltflib")


def commands() -> dict[str, list[str]]:
    """Label -> arguments after ``psdbake`` (the .gltf row only when ../shared is there)."""
    rows = {
        "--version": ["--version"],
        "--help": ["--help"],
        "inspect elbow.glb": ["inspect", str(ELBOW)],
        "inspect --json elbow.glb": ["inspect", "--json", str(ELBOW)],
    }
    if SAMPLE.exists():
        rows["inspect RiggedSimple.gltf"] = ["inspect", str(SAMPLE)]
    return rows


def _psdbake() -> str:
    """The installed console script beside this interpreter (what users run)."""
    script = Path(sys.executable).parent / "psdbake"
    return str(script) if script.exists() else "psdbake"


# What the console script runs, for a source tree given on PYTHONPATH (``--against``).
ENTRY = "import sys; from psdbake.app.cli import main; sys.exit(main())"


def _run(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system, all its threads) of one child run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return wall, cpu


def _variants(against: Path | None) -> dict[str, tuple[list[str], dict[str, str] | None]]:
    """Name -> (command prefix, environment): the installed command; with ``against``, the
    console script's entry run on this tree and on that one (PYTHONPATH), side by side."""
    if against is None:
        return {"": ([_psdbake()], None)}
    entry = [sys.executable, "-P", "-c", ENTRY]  # -P: not the current folder on sys.path
    return {
        f"{tree.name}: ": (entry, {**os.environ, "PYTHONPATH": str(tree)})
        for tree in (against.resolve(), ROOT)
    }


def time_commands(runs: int, against: Path | None = None) -> dict[str, list[tuple[float, float]]]:
    """(wall, CPU) seconds of ``runs`` runs of every command (and variant), interleaved
    (one warm-up each, not counted)."""
    rows = {
        f"{name}`psdbake {label}`": (prefix + args, env)
        for name, (prefix, env) in _variants(against).items()
        for label, args in commands().items()
    }
    for argv, env in rows.values():  # warm the page cache and .pyc files
        _run(argv, env)
    times: dict[str, list[tuple[float, float]]] = {label: [] for label in rows}
    for _ in range(runs):
        for label, (argv, env) in rows.items():
            times[label].append(_run(argv, env))
    return times


def import_costs(args: list[str], top: int = 10) -> tuple[list[tuple[str, int]], list[str]]:
    """The ``top`` costliest packages of one ``psdbake`` run under ``-X importtime``: the
    self time (us) of every module summed per top-level package (so the rows add up, no
    double counting), and which of :data:`WATCHED` it imported."""
    code = f"import sys; from psdbake.app.cli import main; sys.argv[1:] = {args!r}; main()"
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code],
        capture_output=True,
        text=True,
        check=False,
    )
    costs: dict[str, int] = {}
    for line in done.stderr.splitlines():
        parts = line[len("import time:") :].split("|")
        if not line.startswith("import time:") or len(parts) != 3 or not parts[0].strip().isdigit():
            continue  # the header line, or a program's own output
        package = parts[2].strip().split(".")[0]
        costs[package] = costs.get(package, 0) + int(parts[0])
    ranked = sorted(costs.items(), key=lambda item: -item[1])[:top]
    return ranked, [name for name in WATCHED if name in costs]


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def report(runs: int, imports: bool, against: Path | None = None) -> int:
    """Print the table (and the import costs); 0 when every median meets the goal."""
    before = _load()
    times = time_commands(runs, against)
    after = _load()
    print(f"psdbake startup, {runs} runs each, wall seconds (load average {before} -> {after})\n")
    print("| command | wall median | wall min | wall max | CPU median | goal < 0.3 s |")
    print("|---|---:|---:|---:|---:|---|")
    status = 0
    for label, pairs in times.items():
        walls = [wall for wall, _ in pairs]
        median = statistics.median(walls)
        met = median < GOAL_SECONDS
        status |= 0 if met else 1
        print(
            f"| {label} | {median:.3f} | {min(walls):.3f} | {max(walls):.3f} "
            f"| {statistics.median(cpu for _, cpu in pairs):.3f} | {'met' if met else 'missed'} |"
        )
    if imports:
        for label, args in commands().items():
            ranked, seen = import_costs(args)
            print(f"\n`psdbake {label}` imports: {', '.join(seen) or 'none of ' + str(WATCHED)}")
            for name, us in ranked:
                print(f"  {us / 1000:8.1f} ms  {name}")
    return status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="runs per command (default 15)")
    parser.add_argument("--quick", action="store_true", help="3 runs per command (smoke run)")
    parser.add_argument("--imports", action="store_true", help="also the import costs")
    parser.add_argument(
        "--against",
        type=Path,
        metavar="TREE",
        help="also run the commands on the psdbake source tree TREE (e.g. a git worktree of "
        "main) and on this one, side by side in one run (a before/after ratio)",
    )
    args = parser.parse_args(argv)
    report(3 if args.quick else args.runs, args.imports, args.against)
    return 0  # a missed goal is a figure to read, not a failed benchmark


if __name__ == "__main__":
    sys.exit(main())
