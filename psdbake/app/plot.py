"""``psdbake plot``: the driver curves of a bake over each clip, as a PNG (matplotlib).

One panel per clip: the weight of every psdbake target (unitless) against clip time in
seconds, exactly as the file's weights channel holds it (LINEAR keys joined by straight
lines, which is what an engine plays; other interpolations sampled through the glTF sampler
math). With ``--report R.json`` (the bake's report) a second panel under each clip shows
the baked mesh's error at every sampled frame (max vertex distance to exact PSD/WPSD, model
units, log scale) against the bake's tolerance.

matplotlib is optional (the ``plots`` extra); without it the command fails with one line
naming the extra.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from psdbake.bake.curves.readback import BakeView, DriverCurve, read_bake
from psdbake.errors import InputError
from psdbake.gltf.document import load

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

DPI = 100
PANEL_INCHES = (10.0, 3.2)  # width, height of one clip's weights panel
ERROR_INCHES = 1.8  # height of the error panel under it
SPLINE_SAMPLES = 16  # per key interval, to draw a CUBICSPLINE curve


def _pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (files only), or one clear error."""
    try:
        import matplotlib
    except ImportError:
        raise InputError(
            "plot needs matplotlib, which is not installed: pip install matplotlib "
            "(in a psdbake clone, make demo installs it)"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def load_report(path: Path) -> dict:
    """A ``psdbake bake --report`` JSON document (psdbake_report 1), checked lightly."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read the report: {exc.strerror}", path=path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not a JSON report: {exc}", path=path) from None
    if not isinstance(data, dict) or data.get("psdbake_report") != 1:
        raise InputError("not a psdbake report (no 'psdbake_report': 1)", path=path)
    return data


def report_clip(report: dict | None, clip: str) -> dict | None:
    """The report's entry for ``clip`` (None when absent or without per-frame errors)."""
    for entry in (report or {}).get("clips", []):
        if entry.get("name") == clip and entry.get("frame_times"):
            return entry
    return None


def curve_points(curve: DriverCurve) -> tuple[np.ndarray, np.ndarray]:
    """(times, weights) to draw: the keys for LINEAR and STEP, sampled for CUBICSPLINE."""
    if curve.interpolation != "CUBICSPLINE" or curve.keys < 2:
        return curve.times, curve.values
    s = np.linspace(0.0, 1.0, SPLINE_SAMPLES, endpoint=False)
    t = curve.times
    times = np.append((t[:-1, None] + np.diff(t)[:, None] * s).ravel(), t[-1])
    return times, curve.sample(times)


def _weights_panel(ax: Axes, curves: list[DriverCurve], colors: list) -> None:
    for curve, color in zip(curves, colors, strict=True):
        times, values = curve_points(curve)
        step = "steps-post" if curve.interpolation == "STEP" else "default"
        ax.plot(times, values, color=color, lw=1.5, label=curve.target, drawstyle=step)
    ax.set_xlim(*axes_limits(curves))
    ax.set_ylabel("driver weight")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)


def _error_panel(ax: Axes, entry: dict, tolerance: float) -> None:
    times = np.asarray(entry["frame_times"], dtype=np.float64)
    errors = np.asarray(entry["frame_errors"], dtype=np.float64)
    floor = tolerance * 1e-4  # a log axis cannot show an exact zero
    ax.semilogy(
        times,
        np.maximum(errors, floor),
        color="black",
        lw=1.2,
        label="bake error\n(exact 0 at the floor)",
    )
    ax.axhline(tolerance, color="tab:red", ls="--", lw=1.2, label="tolerance")
    ax.set_ylabel("error (model units)")
    ax.grid(True, alpha=0.3, which="both")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)


def figure(view: BakeView, clip: str | None = None, report: dict | None = None) -> Figure:
    """The figure: per clip a weights panel, and an error panel when ``report`` has it."""
    plt = _pyplot()
    clips = view.clips()
    if clip is not None:
        if clip not in clips:
            listed = ", ".join(clips) if clips else "none"
            raise InputError(f"plot: no driver curves for clip {clip!r} (clips: {listed})")
        clips = [clip]
    if not clips:
        raise InputError(f"plot: mesh {view.mesh_name!r} has no driver curves (no clip baked)")
    panels: list[tuple[str, str, dict | None]] = []
    for name in clips:
        panels.append(("weights", name, None))
        entry = report_clip(report, name)
        if report is not None and entry is not None:
            panels.append(("error", name, {**entry, "tolerance": float(report["tolerance"])}))
    heights = [PANEL_INCHES[1] if kind == "weights" else ERROR_INCHES for kind, _, _ in panels]
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(PANEL_INCHES[0], sum(heights) + 0.6),
        gridspec_kw={"height_ratios": heights},
        squeeze=False,
        layout="constrained",
    )
    cmap = plt.get_cmap("tab10" if len(view.target_names) <= 10 else "tab20")
    colors = [cmap(m % cmap.N) for m in range(len(view.target_names))]
    for ax, (_kind, name, errors) in zip(axes[:, 0], panels, strict=True):
        curves = view.curves_of(name)
        if errors is None:
            _weights_panel(ax, curves, colors)
            ax.set_title(f"clip {name!r}: driver curves of {len(curves)} psdbake targets")
        else:
            _error_panel(ax, errors, errors["tolerance"])
            ax.set_xlim(*axes_limits(curves))
        ax.set_xlabel("time (s)")
    fig.suptitle(f"mesh {view.mesh_name!r}: {view.describe()}")
    return fig


def axes_limits(curves: list[DriverCurve]) -> tuple[float, float]:
    """The time range drawn: the clip's first to last driver key (seconds)."""
    times = np.concatenate([c.times for c in curves])
    return float(times.min()), float(times.max())


def write_plot(
    file: Path, out: Path, clip: str | None = None, report_path: Path | None = None
) -> Path:
    """Draw ``file``'s driver curves into the PNG ``out`` (see the module docstring)."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise InputError("plot output must end in .png", path=out)
    if not out.parent.is_dir():
        raise InputError(f"output folder '{out.parent}' does not exist", path=out)
    _pyplot()  # fail on a missing matplotlib before reading anything
    view = read_bake(load(file))
    report = None if report_path is None else load_report(report_path)
    if report is not None and report.get("mesh") != view.mesh_name:
        raise InputError(
            f"the report is for mesh {report.get('mesh')!r}, the file's bake is mesh "
            f"{view.mesh_name!r}",
            path=report_path,
        )
    fig = figure(view, clip, report)
    tmp = out.with_name(f".{out.name}.tmp.png")
    try:
        fig.savefig(tmp, dpi=DPI)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
        _pyplot().close(fig)
    return out
