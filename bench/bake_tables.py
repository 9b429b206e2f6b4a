"""The tables ``python -m bench.bench_bake`` prints: the bake against its floor, the stage
seconds, the scaling rows and the outputs' details (split from ``bench/bench_bake.py``).
"""

from __future__ import annotations

import os
from importlib.metadata import PackageNotFoundError, version
from typing import Any

GOALS = {"psd": 2.0, "wpsd": 5.0}  # issue 11: bake wall / floor wall


def machine() -> dict[str, Any]:
    """bench_core's machine description plus pygltflib's version and the load average."""
    from bench.bench_core import machine as core_machine

    try:
        gltf = version("pygltflib")
    except PackageNotFoundError:
        gltf = "?"
    return {**core_machine(), "pygltflib": gltf, "loadavg": os.getloadavg()}


def main_table(results: dict[str, Any], goals: dict[str, float] | None = None) -> str:
    """The cases against the floor; ``goals`` (case -> x floor) instead of GOALS."""
    goals = GOALS if goals is None else goals
    floor = results["floor"]
    lines = [
        "| case | wall s | CPU s | peak RSS MB | x floor (wall) | goal | output MB "
        "| RSS / output |",
        "|---|---:|---:|---:|---:|---|---:|---:|",
    ]
    for case in ("floor", "psd_baseline", "psd", "wpsd"):
        r = results.get(case)
        if r is None:
            continue
        if "error" in r:
            lines.append(f"| {case} | ({r['error'][:120]}) | | | | | | |")
            continue
        ratio = r["wall"] / floor["wall"] if "wall" in floor else float("nan")
        goal = goals.get(case.removesuffix("_baseline"))
        verdict = "-" if goal is None else f"<= {goal:g}x: {'met' if ratio <= goal else 'NOT met'}"
        size = r.get("output_bytes")
        out_mb = f"{size / 1e6:.1f}" if size else "-"
        per = f"{r['maxrss_mb'] * 2**20 / size:.2f}" if size else "-"
        lines.append(
            f"| {case} | {r['wall']:.2f} | {r['cpu']:.2f} | {r['maxrss_mb']:.0f} | "
            f"{ratio:.2f} | {verdict} | {out_mb} | {per} |"
        )
    return "\n".join(lines)


def stage_table(results: dict[str, Any]) -> str:
    cases = [c for c in ("psd_baseline", "psd", "wpsd") if "stages" in results.get(c, {})]
    stages: list[str] = []
    for c in cases:
        stages += [k for k in results[c]["stages"] if k not in stages]
    lines = ["| stage | " + " | ".join(cases) + " |", "|---|" + "---:|" * len(cases)]
    for k in [*stages, "sum of stages", "process (start, imports, report)"]:
        row = []
        for c in cases:
            r = results[c]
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
    f = results["floor"]
    if "stages" in f:
        s = f["stages"]
        lines.append("")
        lines.append(
            "floor: "
            + ", ".join(f"{k} {v:.2f} s" for k, v in s.items())
            + f" (wall {f['wall']:.2f} s incl. interpreter start)"
        )
    return "\n".join(lines)


def scaling_table(rows: list[tuple[int, int, dict[str, Any]]]) -> str:
    lines = [
        "| vertices | examples | PSD wall s | PSD CPU s | floor wall s | x floor | "
        "peak RSS MB | output MB | CPU us / (vertex x example) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for v, n, res in rows:
        r, f = res.get("psd", {}), res.get("floor", {})
        if "error" in r or "wall" not in r:
            lines.append(f"| {v:,} | {n} | ({r.get('error', 'not run')}) | | | | | | |")
            continue
        v = r.get("vertices", v)
        ratio = f"{r['wall'] / f['wall']:.2f}" if "wall" in f else "-"
        floor = f"{f['wall']:.2f}" if "wall" in f else "-"
        lines.append(
            f"| {v:,} | {n} | {r['wall']:.2f} | {r['cpu']:.2f} | {floor} | {ratio} | "
            f"{r['maxrss_mb']:.0f} | {r['output_bytes'] / 1e6:.1f} | "
            f"{r['cpu'] * 1e6 / (v * n):.2f} |"
        )
    return "\n".join(lines)


def details(results: dict[str, Any]) -> str:
    out = []
    base, psd = results.get("psd_baseline", {}), results.get("psd", {})
    if "sha256" in base and "sha256" in psd:
        same = "the same bytes" if base["sha256"] == psd["sha256"] else "DIFFERENT bytes"
        out.append(f"psd against the baseline's output: {same}")
    for case in ("psd_baseline", "psd", "wpsd"):
        r = results.get(case)
        if r is None or "error" in r:
            continue
        out.append(
            f"{case}: {r['vertices']:,} vertices, {r['targets']} targets, "
            f"{r['samples']} samples -> {r['keys']} keys, max bake error "
            f"{r['max_bake_error']:.3g} (encoding {r['encoding_error']:.3g}, tolerance "
            f"{r['tolerance']:.3g}); output sha256 {r['sha256'][:16]}"
        )
    return "\n".join(out)
