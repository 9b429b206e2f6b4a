"""Solver-core benchmark: PSD and WPSD build + evaluate, against two baselines.

Not a test. ``python -m bench.bench_core [--quick]`` prints a Markdown table; ``main()`` is
what ``bench/run.py`` calls. Every measurement runs in its own subprocess (fresh process,
so ``ru_maxrss`` is per run) and reports:

- wall and CPU seconds (``time.process_time``: all threads, so ~2x wall with 2 BLAS
  threads) of build + solve + evaluate at P poses;
- ``peak MB``: tracemalloc peak of numpy/python allocations *above the inputs and the
  output* (the (N, V, 3) correctives, the skin weights and the (P, V, 3) output buffer are
  allocated before tracing starts): the solver's working memory;
- ``maxrss MB``: the subprocess's resident-set peak (inputs, interpreter and libraries
  included).

Data: C = 16 rotation controls (rotvec); each example moves 1-3 of them; the rest pose is
added. WPSD skin rows: every vertex is bound to 1-4 controls, a primary one plus neighbours
along a chain, with weights quantized to 1/16 (as painted skins are), so unique rows << V.
Baselines, side by side in the same run:
(a) Lewis's per-vertex pseudo-code from the PSD notes: for every vertex build its N x N
    Phi (weighted distances for WPSD), invert it, solve the 3 right-hand sides, synthesize
    at the P poses; a Python loop over a subsample of vertices, time scaled to V;
(b) scipy.interpolate.RBFInterpolator solving the same PSD with vector-valued data of
    3V columns (run on the full V when N * V <= 32M, else on a subsample and scaled).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

N_CONTROLS = 16
POSE_BATCH = 10  # scipy baseline: poses per call
FULL_SIZES = [10_000, 100_000, 1_000_000]
FULL_EXAMPLES = [8, 32, 128]
QUICK_SIZES = [10_000]
QUICK_EXAMPLES = [8, 32]
SCIPY_FULL_LIMIT = 32_000_000  # N * V above this: scipy runs on a subsample, scaled
SCIPY_SUBSAMPLE = 100_000
LOOP_SUBSAMPLE = {8: 2000, 32: 600, 128: 150}


# ---------------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------------


def make_space():  # noqa: ANN201 - imported lazily in the subprocess
    from psdbake.psd import Control, PoseSpace

    return PoseSpace([Control(f"j{i}") for i in range(N_CONTROLS)])


def make_poses(n: int, seed: int) -> list[np.ndarray]:
    """Rotation values (one (n, 4) array per control): each pose moves 1-3 controls."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    rotvec = np.zeros((N_CONTROLS, n, 3))
    for k in range(n):  # a loop over a few example poses, not vertices
        moved = rng.choice(N_CONTROLS, size=rng.integers(1, 4), replace=False)
        rotvec[moved, k] = rng.normal(scale=0.9, size=(moved.size, 3))
    return [Rotation.from_rotvec(r).as_quat() for r in rotvec]


def make_skin(v: int, seed: int) -> np.ndarray:
    """(V, C) quantized skin rows: a primary control plus 0-3 chain neighbours."""
    rng = np.random.default_rng(seed)
    # vertices of one body part are contiguous in real meshes (primitives, topology order);
    # shuffled=True gives the incoherent worst case
    primary = np.sort(rng.integers(0, N_CONTROLS, size=v))
    influences = rng.integers(1, 5, size=v)
    raw = np.zeros((v, N_CONTROLS))
    falloff = rng.random((v, 4)) ** 2
    for j in range(4):  # over influence slots
        col = (primary + j) % N_CONTROLS
        w = np.where(j == 0, 1.0, falloff[:, j] * (j < influences))
        raw[np.arange(v), col] += w
    raw /= raw.sum(1, keepdims=True)
    q = np.round(raw * 16) / 16
    q[np.arange(v), primary] += 1.0 - q.sum(1)  # keep sums at 1 after quantization
    return np.clip(q, 0.0, None)


def make_inputs(v: int, n: int, p: int) -> dict[str, Any]:
    space = make_space()
    examples = space.features(make_poses(n, seed=1))
    queries = space.features(make_poses(p, seed=2))
    rng = np.random.default_rng(3)
    correctives = rng.standard_normal((n + 1, v, 3))
    correctives[0] = 0.0  # rest
    return dict(
        space=space,
        examples=examples,
        queries=queries,
        correctives=correctives,
        names=[f"pose{k}" for k in range(n)],
    )


# ---------------------------------------------------------------------------------------
# one measured case (runs in a subprocess)
# ---------------------------------------------------------------------------------------


def _run_psd(d: dict[str, Any], p: int) -> dict[str, Any]:
    from psdbake.psd import build, solve

    solver = solve(build(d["examples"], d["names"], space=d["space"]))
    res = solver.evaluate_deltas(d["queries"], d["correctives"], out=d["out"])
    return dict(check=float(res[:, ::997].sum()), condition=solver.condition)


def _run_wpsd(d: dict[str, Any], p: int) -> dict[str, Any]:
    from psdbake.psd import wpsd

    solver = wpsd.solve(wpsd.build(d["examples"], d["names"], d["skin"], space=d["space"]))
    # all P poses in one call: without the matrix cache, each call re-solves the rows
    res = solver.evaluate_deltas(d["queries"], d["correctives"], out=d["out"])
    return dict(
        check=float(res[:, ::997].sum()),
        unique_rows=int(solver.rows.shape[0]),
        cached=solver.cached,
        condition=solver.worst_condition,
        merged_rows=solver.merged_rows,
    )


def _run_loop(d: dict[str, Any], p: int, weighted: bool) -> dict[str, Any]:
    """Lewis's per-vertex pseudo-code on a subsample; returns time scaled to V."""
    space, f = d["space"], d["examples"]
    rest = space.rest_features()[None]
    f = np.concatenate([rest, f])
    n = f.shape[0]
    v = d["correctives"].shape[1]
    m = min(v, LOOP_SUBSAMPLE.get(n - 1, 200))
    d2 = space.control_sq_distances(f, f)  # (N, N, C) shared distance tables
    dq = space.control_sq_distances(d["queries"], f)  # (P, N, C)
    iu = np.triu_indices(n, k=1)
    sigma = float(np.sqrt(d2.sum(-1))[iu].mean())
    skin = d["skin"]
    corr = d["correctives"]
    out = np.empty((p, m, 3))
    from threadpoolctl import threadpool_limits

    # one BLAS thread, as in the library's small-product loop: 2 threads on small inverses
    # only add hand-off time (and would flatter the comparison)
    limit = threadpool_limits(limits=1, user_api="blas")
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(m):  # the baseline IS the per-vertex loop
        w = skin[i] if weighted else np.ones(N_CONTROLS)
        phi = np.exp(-(d2 @ w) / (2 * sigma**2))
        # a 1e-9 ridge: examples the vertex cannot tell apart would make inv() fail; same cost
        r_inv = np.linalg.inv(phi + 1e-9 * np.eye(n))
        coeff = r_inv @ corr[:, i, :]  # wx, wy, wz
        out[:, i, :] = np.exp(-(dq @ w) / (2 * sigma**2)) @ coeff
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    limit.restore_original_limits()
    return dict(subsample=m, scaled_wall=wall * v / m, scaled_cpu=cpu * v / m)


def _run_scipy(d: dict[str, Any], p: int) -> dict[str, Any]:
    from scipy.interpolate import RBFInterpolator

    from psdbake.psd.kernels import scipy_epsilon

    space, f = d["space"], d["examples"]
    f = np.concatenate([space.rest_features()[None], f])
    n = f.shape[0]
    v = d["correctives"].shape[1]
    m = v if n * v <= SCIPY_FULL_LIMIT else min(v, SCIPY_SUBSAMPLE)
    # scipy needs Euclidean features: rotvec features are Euclidean-equivalent only away
    # from pi; the cost, not the values, is compared here
    dist = np.sqrt(((f[:, None] - f[None]) ** 2).sum(-1))
    sigma = float(dist[np.triu_indices(n, k=1)].mean())
    data = d["correctives"][:, :m, :].reshape(n, -1)
    t0, c0 = time.perf_counter(), time.process_time()
    interp = RBFInterpolator(
        f, data, kernel="gaussian", epsilon=scipy_epsilon("gaussian", sigma), degree=-1
    )
    check = 0.0
    for lo in range(0, p, POSE_BATCH):
        check += float(interp(d["queries"][lo : lo + POSE_BATCH])[:, ::997].sum())
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return dict(subsample=m, scaled_wall=wall * v / m, scaled_cpu=cpu * v / m, check=check)


def run_case(kind: str, v: int, n: int, p: int) -> dict[str, Any]:
    d = make_inputs(v, n, p)
    if kind in ("wpsd", "loop_wpsd"):
        d["skin"] = make_skin(v, seed=4)
    if kind == "loop_psd":
        d["skin"] = None
    if kind in ("psd", "wpsd"):  # the (P, V, 3) output is the caller's, like the inputs
        # touched before timing: first-touch page faults of a fresh multi-GB buffer cost
        # seconds on a VM and measure the kernel, not the solver
        d["out"] = np.empty((p, v, 3))
        d["out"].fill(0.0)  # np.zeros would hand out lazily-mapped pages
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    tracemalloc.reset_peak()
    t0, c0 = time.perf_counter(), time.process_time()
    if kind == "psd":
        info = _run_psd(d, p)
    elif kind == "wpsd":
        info = _run_wpsd(d, p)
    elif kind == "loop_psd":
        info = _run_loop(d, p, weighted=False)
    elif kind == "loop_wpsd":
        info = _run_loop(d, p, weighted=True)
    elif kind == "scipy":
        info = _run_scipy(d, p)
    else:
        raise SystemExit(f"unknown case kind {kind!r}")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    maxrss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return dict(
        kind=kind,
        V=v,
        N=n,
        P=p,
        wall=wall,
        cpu=cpu,
        peak_mb=(peak - base) / 2**20,
        maxrss_mb=maxrss,
        **info,
    )


def _subprocess_case(kind: str, v: int, n: int, p: int, timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--case", f"{kind},{v},{n},{p}"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return dict(kind=kind, V=v, N=n, P=p, error=f"timeout after {timeout:.0f} s")
    if res.returncode != 0:
        return dict(kind=kind, V=v, N=n, P=p, error=res.stderr.strip().splitlines()[-1:])
    return json.loads(res.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------


def machine() -> dict[str, Any]:
    import scipy
    from threadpoolctl import threadpool_info

    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    blas = [
        f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')}, "
        f"{i.get('num_threads')} threads)"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]
    return dict(
        nproc=os.cpu_count(),
        cpu=model,
        python=platform.python_version(),
        numpy=np.__version__,
        scipy=scipy.__version__,
        blas="; ".join(blas),
        openblas_coretype=os.environ.get("OPENBLAS_CORETYPE", "(unset)"),
    )


def _fmt_time(r: dict[str, Any], scaled: bool = False) -> str:
    if "error" in r:
        return f"({r['error']})"
    if scaled:
        note = "" if r["subsample"] == r["V"] else f" (x{r['V'] / r['subsample']:.0f})"
        return f"{r['scaled_wall']:.3g} / {r['scaled_cpu']:.3g}{note}"
    return f"{r['wall']:.3g} / {r['cpu']:.3g}"


def table(results: list[dict[str, Any]]) -> str:
    by = {(r["kind"], r["V"], r["N"]): r for r in results}
    keys = sorted({(r["V"], r["N"]) for r in results})
    lines = [
        "| V | N | PSD s (wall/CPU) | PSD peak MB | scipy RBF s | PSD loop s | "
        "WPSD s (wall/CPU) | WPSD peak MB | WPSD maxrss MB | unique rows | WPSD loop s | "
        "loop / WPSD |",
        "|---:|---:|---|---:|---|---|---|---:|---:|---:|---|---:|",
    ]
    for v, n in keys:
        psd, wp = by.get(("psd", v, n), {}), by.get(("wpsd", v, n), {})
        sc, lp, lw = (by.get((k, v, n), {}) for k in ("scipy", "loop_psd", "loop_wpsd"))
        speedup = (
            f"{lw['scaled_wall'] / wp['wall']:.0f}x"
            if "scaled_wall" in lw and "wall" in wp
            else "-"
        )
        lines.append(
            f"| {v:,} | {n} | {_fmt_time(psd) if psd else '-'} | "
            f"{psd.get('peak_mb', float('nan')):.0f} | "
            f"{_fmt_time(sc, True) if sc else '-'} | {_fmt_time(lp, True) if lp else '-'} | "
            f"{_fmt_time(wp) if wp else '-'} | {wp.get('peak_mb', float('nan')):.0f} | "
            f"{wp.get('maxrss_mb', float('nan')):.0f} | {wp.get('unique_rows', '-')} | "
            f"{_fmt_time(lw, True) if lw else '-'} | {speedup} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10k vertices, 8 and 32 examples")
    parser.add_argument("--poses", type=int, default=100, help="poses evaluated (default 100)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per case")
    parser.add_argument("--json", type=Path, help="also write the raw results here")
    parser.add_argument("--case", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.case:
        kind, v, n, p = args.case.split(",")
        print(json.dumps(run_case(kind, int(v), int(n), int(p))))
        return 0
    sizes = QUICK_SIZES if args.quick else FULL_SIZES
    examples = QUICK_EXAMPLES if args.quick else FULL_EXAMPLES
    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()), flush=True)
    results = []
    for v in sizes:
        for n in examples:
            for kind in ("psd", "wpsd", "scipy", "loop_psd", "loop_wpsd"):
                r = _subprocess_case(kind, v, n, args.poses, args.timeout)
                results.append(r)
                print(
                    f"  {kind:9s} V={v:>9,} N={n:>3}: "
                    + (
                        str(r.get("error"))
                        if "error" in r
                        else f"wall {r['wall']:.3g} s, peak {r['peak_mb']:.0f} MB"
                        + (f", unique rows {r['unique_rows']}" if "unique_rows" in r else "")
                    ),
                    flush=True,
                )
    print()
    print(f"P = {args.poses} poses, C = {N_CONTROLS} rotation controls, rest included")
    print(table(results))
    if args.json:
        args.json.write_text(json.dumps(dict(machine=info, results=results), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
