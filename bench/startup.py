"""Startup benchmark: wall time of the installed ``psdbake`` command on small inputs.

Not a test. ``python -m bench.startup [--runs N] [--imports]``. Each command below runs
``N`` times (default 15), the commands interleaved round-robin so that load from other
processes spreads over all of them; the table gives the median, minimum and maximum wall
seconds (process start to exit, output to /dev/null), the median CPU seconds (user +
system of the child and its threads: what the wall time would be on an idle core, less
sensitive to other load than the wall time) and the load average before and after. The
children read compiled .pyc files (a temporary PYTHONPYCACHEPREFIX, written by the warm-up
run), as an installed psdbake has them. The goal (issue 11) is a wall median under 0.3 s
on a quiet machine for every row.

``--against TREE`` times the console script's entry on another psdbake source tree (say a
``git worktree`` of main) and on this one instead, interleaved in the same run, so that a
before/after ratio sees the same load. ``--imports`` adds, per command, the ten costliest
top-level packages under ``python -X importtime`` (the self times of a package's modules
summed, the least of three runs after a warm-up, still noisy), and which of numpy, scipy,
pydantic, rich, yaml, pygltflib it imported.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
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
ENTRY = "import sys; from psdbake.cli import main; sys.exit(main())"


def _run(argv: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system, all its threads) of one child run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=True, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return wall, cpu


def _child_env(pycache: Path, **extra: str) -> dict[str, str]:
    """The children's environment: .pyc files written and read under ``pycache``, as an
    installed package has them compiled (an editable install under
    PYTHONDONTWRITEBYTECODE would compile psdbake's sources on every run instead)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    return {**env, "PYTHONPYCACHEPREFIX": str(pycache), **extra}


def _variants(against: Path | None, pycache: Path) -> dict[str, tuple[list[str], dict[str, str]]]:
    """Name -> (command prefix, environment): the installed command; with ``against``, the
    console script's entry run on that tree and on this one (PYTHONPATH), side by side."""
    if against is None:
        return {"": ([_psdbake()], _child_env(pycache))}
    entry = [sys.executable, "-P", "-c", ENTRY]  # -P: not the current folder on sys.path
    return {
        f"{tree.name}: ": (entry, _child_env(pycache, PYTHONPATH=str(tree)))
        for tree in (against.resolve(), ROOT)
    }


def time_commands(runs: int, against: Path | None = None) -> dict[str, list[tuple[float, float]]]:
    """(wall, CPU) seconds of ``runs`` runs of every command (and variant), interleaved
    (one warm-up each, not counted)."""
    with tempfile.TemporaryDirectory(prefix="psdbake-pyc-") as pycache:
        rows = {
            f"{name}`psdbake {label}`": (prefix + args, env)
            for name, (prefix, env) in _variants(against, Path(pycache)).items()
            for label, args in commands().items()
        }
        for argv, env in rows.values():  # warm the page cache and write the .pyc files
            _run(argv, env)
        times: dict[str, list[tuple[float, float]]] = {label: [] for label in rows}
        for _ in range(runs):
            for label, (argv, env) in rows.items():
                times[label].append(_run(argv, env))
    return times


def import_costs(
    args: list[str], tree: Path = ROOT, top: int = 10, repeat: int = 4
) -> tuple[list[tuple[str, int]], list[str]]:
    """The ``top`` costliest packages of a ``psdbake ARGS`` run (source tree ``tree``) under
    ``-X importtime``: the self time (us) of every module summed per top-level package (so
    the rows add up, no double counting), the least over ``repeat - 1`` runs (the first
    one writes the .pyc files the others read, as for the timings), and which of
    :data:`WATCHED` it imported."""
    code = f"import sys; from psdbake.cli import main; sys.argv[1:] = {args!r}; main()"
    with tempfile.TemporaryDirectory(prefix="psdbake-pyc-") as pycache:
        env = _child_env(Path(pycache), PYTHONPATH=str(tree))
        runs = [
            subprocess.run(
                [sys.executable, "-P", "-X", "importtime", "-c", code],
                capture_output=True,
                text=True,
                check=False,
                env=env,
            ).stderr
            for _ in range(repeat)
        ]
    best: dict[str, int] = {}
    for stderr in runs[1:]:
        costs: dict[str, int] = {}
        for line in stderr.splitlines():
            parts = line[len("import time:") :].split("|")
            if not line.startswith("import time:") or len(parts) != 3:
                continue
            if not parts[0].strip().isdigit():
                continue  # the header line
            package = parts[2].strip().split(".")[0]
            costs[package] = costs.get(package, 0) + int(parts[0])
        best = {k: min(v, best.get(k, v)) for k, v in costs.items()}
    ranked = sorted(best.items(), key=lambda item: -item[1])[:top]
    return ranked, [name for name in WATCHED if name in best]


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
    trees = [ROOT] if against is None else [against.resolve(), ROOT]
    for tree in trees if imports else []:
        for label, args in commands().items():
            ranked, seen = import_costs(args, tree)
            print(
                f"\n{tree.name}: `psdbake {label}` imports: "
                f"{', '.join(seen) or 'none of ' + ', '.join(WATCHED)}"
            )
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
