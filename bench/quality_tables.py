"""The markdown tables of ``make quality`` (``bench/out/quality/tables.md``).

Split from ``bench/quality.py`` (issue 28).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from bench.quality_cases import PARAMS
from bench.quality_sweep import KERNELS, SIGMA_RULES, RigData

#: appends one line of markdown
Add = Callable[[str], None]

#: (kernel, sigma rule) rows of the number-of-examples table
N_TABLE_CONFIGS = [
    ("gaussian", "mean"),
    ("gaussian", "nn"),
    ("inverse_multiquadric", "nn"),
    ("wendland", "mean"),
]


# ----------------------------------------------------------------------------- tables
def fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.2e}"


def pick(rows: list[dict], **kw) -> dict | None:
    """First row matching ``kw`` (clamped PSD rows only when asked for with clamp=True)."""
    for r in rows:
        if r.get("clamp") and not kw.get("clamp"):
            continue
        if all(r.get(k) == v for k, v in kw.items()):
            return r
    return None


def ok(r: dict | None) -> bool:
    return r is not None and not r["status"].startswith("n/a")


def cell(r: dict | None) -> str:
    if not ok(r):
        return "n/a"
    return (
        f"{r['held_rms']:.2e} / {r['held_max']:.2e} | {r['far_rms']:.2e} / "
        f"{r['far_max']:.2e} | {r['far_harmed']}/{r['far_poses']}"
    )


def _headline(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """The headline table: every method at the default N, sigma auto."""
    add("### Headline: default N, sigma auto (gaussian unless named)\n")
    add(
        "Vertex error relative to the bbox diagonal. Far harmed: far poses where the method's "
        "RMS or max error exceeds LBS alone's by more than 5%.\n"
    )
    add("| rig | N | method | held-out RMS | held-out max | far RMS | far max | far harmed |")
    add("|---|---|---|---|---|---|---|---|")
    for name, data in datas.items():
        n0 = data.case.n_default
        base = dict(rig=name, kernel="gaussian", sigma_rule="mean", n_arg=n0)
        entries = [
            ("LBS alone", pick(rows, rig=name, method="lbs")),
            ("PSD rotvec", pick(rows, method="psd", param="rotvec", **base)),
            ("PSD swing_twist", pick(rows, method="psd", param="swing_twist", **base)),
            (
                "WPSD rotvec, row sigma (core default)",
                pick(rows, method="wpsd", param="rotvec", sigma_base="row", **base),
            ),
            (
                "WPSD rotvec, global sigma (what bake does)",
                pick(rows, method="wpsd", param="rotvec", sigma_base="global", **base),
            ),
            (
                "PSD rotvec, wendland",
                pick(rows, method="psd", param="rotvec", **{**base, "kernel": "wendland"}),
            ),
            (
                "WPSD rotvec, wendland, row sigma",
                pick(
                    rows,
                    method="wpsd",
                    param="rotvec",
                    sigma_base="row",
                    **{**base, "kernel": "wendland"},
                ),
            ),
        ]
        for label, r in entries:
            if not ok(r):
                add(f"| {name} | {len(data.examples(n0)[0])} | {label} | n/a | | | | |")
                continue
            add(
                f"| {name} | {len(data.examples(n0)[0])} | {label} | {r['held_rms']:.2e} | "
                f"{r['held_max']:.2e} | {r['far_rms']:.2e} | {r['far_max']:.2e} | "
                f"{r['far_harmed']}/{r['far_poses']} |"
            )
    add("")


def _kernel_grid(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """Per rig, kernels x sigma rules (rotvec, default N)."""
    # kernel x sigma grid per rig (rotvec, default N): held-out RMS and far harm
    add("### Kernels x sigma rules (rotvec, default N)\n")
    add(
        "Held-out RMS (far RMS); `!k` = k far poses harmed; n/a = not solvable (WPSD has no "
        "linear tail; ill-conditioned). LBS alone in the first row.\n"
    )
    for name, data in datas.items():
        lbs = pick(rows, rig=name, method="lbs")
        n0 = data.case.n_default
        add(f"**{name}** (LBS alone: {lbs['held_rms']:.2e} ({lbs['far_rms']:.2e}))\n")
        add("| method | kernel | " + " | ".join(SIGMA_RULES) + " |")
        add("|---|---|" + "---|" * len(SIGMA_RULES))
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            for kernel in KERNELS:
                cells = []
                for rule in SIGMA_RULES:
                    r = pick(
                        rows,
                        rig=name,
                        method=method,
                        sigma_base=base,
                        kernel=kernel,
                        sigma_rule=rule,
                        param="rotvec",
                        n_arg=n0,
                    )
                    if not ok(r):
                        cells.append("n/a")
                        continue
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
                if all(c == "n/a" for c in cells) and method == "wpsd":
                    continue
                label = method.upper() + (f" {base}" if base else "")
                add(f"| {label} | {kernel} | " + " | ".join(cells) + " |")
        add("")


def _parameterizations(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """Rotation parameterizations (gaussian, sigma auto, default N)."""
    add("### Rotation parameterizations (gaussian, sigma auto, default N)\n")
    add("Held-out RMS (far RMS), `!k` far poses harmed.\n")
    add("| rig | method | " + " | ".join([*PARAMS, "twist"]) + " |")
    add("|---|---|" + "---|" * (len(PARAMS) + 1))
    for name, data in datas.items():
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            cells = []
            for param in [*PARAMS, "twist"]:
                r = pick(
                    rows,
                    rig=name,
                    method=method,
                    sigma_base=base,
                    kernel="gaussian",
                    sigma_rule="mean",
                    param=param,
                    n_arg=data.case.n_default,
                )
                if r is None:
                    cells.append("")
                elif not ok(r):
                    cells.append("n/a")
                else:
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
            add(
                f"| {name} | {method.upper()}{' ' + base if base else ''} | "
                + " | ".join(cells)
                + " |"
            )
    add("")


def _examples_table(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """Per rig, the errors against the number of examples N (rotvec)."""
    add("### Number of examples (rotvec)\n")
    add("Held-out RMS (far RMS), `!k` far poses harmed.\n")
    for name, data in datas.items():
        ns = data.case.n_values
        labels = [str(len(data.examples(n)[0])) for n in ns]
        add(f"**{name}**\n")
        add("| method | " + " | ".join(f"N={x}" for x in labels) + " |")
        add("|---|" + "---|" * len(ns))
        lbs = pick(rows, rig=name, method="lbs")
        add(
            "| LBS alone | "
            + " | ".join(f"{lbs['held_rms']:.2e} ({lbs['far_rms']:.2e})" for _ in ns)
            + " |"
        )
        for method, base in (("psd", None), ("wpsd", "row"), ("wpsd", "global")):
            for kernel, rule in N_TABLE_CONFIGS:
                cells = []
                for n in ns:
                    r = pick(
                        rows,
                        rig=name,
                        method=method,
                        sigma_base=base,
                        kernel=kernel,
                        sigma_rule=rule,
                        param="rotvec",
                        n_arg=n,
                    )
                    if not ok(r):
                        cells.append("n/a")
                        continue
                    harm = f" !{r['far_harmed']}" if r["far_harmed"] else ""
                    cells.append(f"{r['held_rms']:.2e} ({r['far_rms']:.2e}){harm}")
                add(
                    f"| {method.upper()}{' ' + base if base else ''} {kernel} {rule} | "
                    + " | ".join(cells)
                    + " |"
                )
        add("")


def _defaults_default_n(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """Each configuration across the rigs at their default N."""
    add("### Defaults across rigs\n")
    add(
        "Per configuration (default N): geometric mean over the 5 rigs of held-out RMS / LBS "
        "held-out RMS (lower is better), worst far RMS / LBS far RMS over rigs, far poses "
        "harmed in total (of " + str(sum(len(d.far.names) for d in datas.values())) + ").\n"
    )
    add(
        "| method | kernel | sigma | param | held/LBS (geo-mean) | worst far/LBS | far harmed |"
        " rigs solved |"
    )
    add("|---|---|---|---|---|---|---|---|")
    agg = aggregate(rows, datas)
    for a in sorted(agg, key=lambda a: (a["method"], a["sigma_base"] or "", a["geo"])):
        add(
            f"| {a['method'].upper()}{' ' + a['sigma_base'] if a['sigma_base'] else ''} | "
            f"{a['kernel']} | {a['sigma_rule']} | {a['param']} | {a['geo']:.3f} | "
            f"{a['worst_far']:.2f} | {a['harmed']} | {a['solved']}/{a['total']} |"
        )
    add("")


def _defaults_every_n(rows: list[dict], datas: dict[str, RigData], add: Add) -> None:
    """Each configuration across every (rig, N) pair of the sweep."""
    add("### Defaults across rigs and every N\n")
    add(
        "Same measures over every (rig, N) pair of the sweep ("
        + str(sum(len(d.case.n_values) for d in datas.values()))
        + " pairs): geometric mean "
        "of held-out RMS / LBS, worst far RMS / LBS, far poses harmed (of "
        + str(sum(len(d.case.n_values) * len(d.far.names) for d in datas.values()))
        + "), pairs solved.\n"
    )
    add(
        "| method | kernel | sigma | param | held/LBS (geo-mean) | worst far/LBS | far harmed |"
        " pairs solved |"
    )
    add("|---|---|---|---|---|---|---|---|")
    agg = aggregate(rows, datas, every_n=True)
    for a in sorted(agg, key=lambda a: (a["method"], a["sigma_base"] or "", a["geo"])):
        add(
            f"| {a['method'].upper()}{' ' + a['sigma_base'] if a['sigma_base'] else ''} | "
            f"{a['kernel']} | {a['sigma_rule']} | {a['param']} | {a['geo']:.3f} | "
            f"{a['worst_far']:.2f} | {a['harmed']} | {a['solved']}/{a['total']} |"
        )
    add("")


def _bake_table(bakes: list[dict], add: Add) -> None:
    """The bake path: each baked file against the in-memory result."""
    add("### Bake path (glTF written by bake_file, read back, morph-then-skin at the clip keys)\n")
    add(
        "| rig | method | N | targets | clip keys checked | max \\|baked - in-memory\\| | "
        "tolerance | within | held-out RMS (baked) | far RMS (baked) | bake s |"
    )
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    for b in bakes:
        add(
            f"| {b['rig']} | {b['method'].upper()} | {b['n']} | {b['targets']} | "
            f"{b['frames']} | {b['max_diff']:.2e} ({b['max_diff_rel']:.1e} diag) | "
            f"{b['tolerance']:.2e} | {'yes' if b['within'] else 'NO'} | "
            f"{b['held_rms_baked']:.2e} | {b['far_rms_baked']:.2e} | {b['seconds']:.1f} |"
        )
    add("")


def tables(rows: list[dict], bakes: list[dict], datas: dict[str, RigData]) -> str:
    """Every table of ``tables.md``, in order."""
    out: list[str] = []
    for section in (
        _headline,
        _kernel_grid,
        _parameterizations,
        _examples_table,
        _defaults_default_n,
        _defaults_every_n,
    ):
        section(rows, datas, out.append)
    if bakes:
        _bake_table(bakes, out.append)
    return "\n".join(out)


def aggregate(rows: list[dict], datas: dict[str, RigData], every_n: bool = False) -> list[dict]:
    """Per configuration over rigs (default N) or over every (rig, N) pair."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        if r["method"] == "lbs" or r.get("param") == "twist":
            continue
        if not every_n and r["n_arg"] != datas[r["rig"]].case.n_default:
            continue
        key = (
            r["method"] + (" clamp" if r.get("clamp") else ""),
            r["sigma_base"],
            r["kernel"],
            r["sigma_rule"],
            r["param"],
        )
        groups.setdefault(key, []).append(r)
    out = []
    for (method, base, kernel, rule, param), rs in groups.items():
        good = [r for r in rs if ok(r)]
        if not good:
            continue
        ratios, far = [], []
        for r in good:
            lbs = pick(rows, rig=r["rig"], method="lbs")
            ratios.append(r["held_rms"] / lbs["held_rms"])
            far.append(r["far_rms"] / lbs["far_rms"])
        out.append(
            {
                "method": method,
                "sigma_base": base,
                "kernel": kernel,
                "sigma_rule": rule,
                "param": param,
                "solved": len(good),
                "total": len(rs),
                "geo": float(math.exp(np.mean(np.log(ratios))))
                if len(good) == len(rs)
                else float("nan"),
                "worst_far": float(max(far)),
                "harmed": sum(r["far_harmed"] for r in good),
            }
        )
    return [a for a in out if a["solved"] == a["total"]] + [
        a for a in out if a["solved"] < a["total"]
    ]
