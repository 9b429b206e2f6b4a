"""The plots of ``make quality`` (``bench/plots/``; matplotlib optional).

Split from ``bench/quality.py`` (issue 28).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.quality_sweep import RIDGE, RigData, relative_values, rule_sigma
from bench.quality_tables import ok
from fixtures.truth import load_rig
from psdbake.psd.solve import build as psd_build
from psdbake.psd.solve import solve as psd_solve

ROOT = Path(__file__).resolve().parent.parent

OUT = ROOT / "bench" / "out" / "quality"
PLOTS = ROOT / "bench" / "plots"
PLOT_LINES = [
    ("psd", None, "gaussian", "mean", "o-"),
    ("psd", None, "gaussian", "nn", "o--"),
    ("psd", None, "wendland", "mean", "o:"),
    ("wpsd", "row", "gaussian", "mean", "s-"),
    ("wpsd", "row", "gaussian", "nn", "s--"),
    ("wpsd", "global", "gaussian", "mean", "^-"),
]


# ----------------------------------------------------------------------------- plots
def plot_error_vs_n(rows: list[dict], datas: dict[str, RigData]) -> Path | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed (pip install '.[plots]'): skipping plots")
        return None
    fig, axes = plt.subplots(2, len(datas), figsize=(4 * len(datas), 6.5), squeeze=False)
    for col, name in enumerate(datas):
        lbs = next(r for r in rows if r["rig"] == name and r["method"] == "lbs")
        for rowi, key in enumerate(("held_rms", "far_rms")):
            ax = axes[rowi, col]
            for method, base, kernel, rule, style in PLOT_LINES:
                sel = sorted(
                    (
                        r
                        for r in rows
                        if r["rig"] == name
                        and r["method"] == method
                        and r.get("sigma_base") == base
                        and r.get("kernel") == kernel
                        and r.get("sigma_rule") == rule
                        and r.get("param") == "rotvec"
                        and not r.get("clamp")
                        and ok(r)
                    ),
                    key=lambda r: r["n"],
                )
                label = method.upper() + (f" {base}" if base else "") + f" {kernel} {rule}"
                ax.plot([r["n"] for r in sel], [r[key] for r in sel], style, label=label)
            ax.axhline(lbs[key], color="k", lw=1, ls=":", label="LBS alone")
            ax.set_yscale("log")
            ax.set_title(f"{name}: {'held-out' if rowi == 0 else 'far'} poses", fontsize=10)
            ax.set_xlabel("examples N")
            if col == 0:
                ax.set_ylabel("RMS vertex error / bbox diagonal")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(
        "Error against number of examples (rotvec; WPSD row = per-row sigma, "
        "global = one sigma, what the bake passes)"
    )
    fig.tight_layout()
    PLOTS.mkdir(parents=True, exist_ok=True)
    path = PLOTS / "error_vs_examples.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_driver_weights(datas: dict[str, RigData]) -> Path | None:
    """Elbow: PSD cardinal weights over the fixture's Flex clip (0 -> 120 -> 0 deg) for three
    kernel / sigma choices; and the fixture elbow spec baked, its weights channel read back."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from psdbake.bake.pipeline import bake_file
    from psdbake.gltf.document import load
    from psdbake.rig.clips import find_clip, read_clips, sample_channel, sample_clip
    from psdbake.rig.mesh import find_mesh, read_mesh

    fixture = load_rig(ROOT / "fixtures" / "elbow" / "elbow.glb", "Arm")
    clip = find_clip(fixture.clips, "Flex")
    t = np.linspace(clip.start, clip.start + clip.duration, 241)
    values = relative_values(fixture, ["lowerarm"], sample_clip(fixture.skeleton, clip, t))
    data = datas["elbow"]
    names, ex_values, _, _ = data.examples(data.case.n_default)
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    panels = (("gaussian", "mean"), ("gaussian", "0.5mean"), ("wendland", "mean"))
    for ax, (kernel, rule) in zip(axes[:3], panels, strict=True):
        space = data.space("rotvec")
        fx = space.features(ex_values)
        allx = np.concatenate([space.rest_features()[None], fx])
        sigma = rule_sigma(rule, space.distance_matrix(allx, allx))
        solver = psd_solve(
            psd_build(fx, names, space=space, kernel=kernel, sigma=sigma, ridge=RIDGE)
        )
        w = solver.evaluate(space.features(values))
        for k, n in enumerate(solver.names):
            ax.plot(t, w[:, k], label=n)
        ax.set_title(f"elbow PSD N=4, {kernel}, sigma {rule} = {sigma:.2f} rad", fontsize=10)
        ax.set_xlabel("Flex clip time (s): 0 -> 120 deg -> 0")
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("driver weight c_k(x(t))")
    axes[0].legend(fontsize=7)
    # the fixture spec (5 examples, swing_twist) baked: curve keys as written vs exact
    out = OUT / "elbow_fixture_psd_baked.glb"
    bake_file(
        ROOT / "fixtures" / "elbow" / "elbow.glb",
        ROOT / "fixtures" / "elbow" / "elbow.psd.yaml",
        out,
        force=True,
    )
    doc = load(out)
    mesh = read_mesh(doc, find_mesh(doc, "Arm"))
    baked_clip = find_clip(read_clips(doc), "Flex")
    ch = next(c for c in baked_clip.channels if c.path == "weights")
    keys = ch.values()
    dense = sample_channel(ch, t)
    block = doc.json["meshes"][mesh.index]["extras"]["psdbake"]
    first = block.get("first_target", mesh.target_count - keys.shape[1])
    ax = axes[3]
    for m in range(first, mesh.target_count):
        (line,) = ax.plot(t, dense[:, m], lw=1, label=mesh.target_names[m])
        ax.plot(ch.input, keys[:, m], ".", color=line.get_color(), ms=4)
    ax.set_title(
        "fixture elbow.psd.yaml baked: weights channel\n(lines: LINEAR playback, "
        f"dots: {len(ch.input)} keys)",
        fontsize=9,
    )
    ax.set_xlabel("Flex clip time (s)")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = PLOTS / "driver_weights.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
