"""``psdbake plot``: the PNG shows the baked channels, checked by reading its pixels back.

For every curve, the pixels of its colour inside its panel are found in the PNG and mapped
back to data coordinates through the panel's transform; the highest such pixel must sit at
the peak of the glTF weights channel read straight from the file (not through psdbake's
reader), within 2 pixels (a 1.5 px line's half width plus antialiasing). The time axis must
span the clip's first to last key, and the error panel's worst frame must be the report's
max error.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from psdbake.app.cli import app
from psdbake.bake.curves.readback import read_bake
from psdbake.bake.pipeline import bake_file
from psdbake.gltf.document import load
from psdbake.rig.clips import read_clips

pytest.importorskip("matplotlib", reason="matplotlib missing (pip install '.[plots]')")
import matplotlib.image as mpimg  # noqa: E402

from psdbake.app.plot import DPI, figure, load_report  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
runner = CliRunner()
PIXELS = 2.0  # tolerance on positions read from the image, in pixels
COLOUR = 0.12  # max RGB distance of a pixel to its line's colour (antialiased edges excluded)


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("plot")
    files = {}
    for rig in ("finger", "morphs"):
        files[rig] = out / f"{rig}.glb"
        report = bake_file(
            FIXTURES / rig / f"{rig}.glb", FIXTURES / rig / f"{rig}.psd.yaml", files[rig]
        )
        files[f"{rig}_report"] = out / f"{rig}.json"
        files[f"{rig}_report"].write_text(json.dumps(report.to_json()))
    return files


def _render(fig, path: Path) -> np.ndarray:
    fig.savefig(path, dpi=DPI)
    image = mpimg.imread(path)
    assert image.shape[2] in (3, 4) and image.dtype == np.float32
    return image[:, :, :3]


def _pixels_of(image: np.ndarray, ax, colour) -> np.ndarray:
    """Display coordinates (n, 2) of pixels of ``colour`` inside ``ax``'s bounding box."""
    height = image.shape[0]
    box = ax.get_window_extent()
    rows, cols = np.nonzero(np.linalg.norm(image - np.asarray(colour[:3]), axis=2) < COLOUR)
    xy = np.column_stack([cols + 0.5, height - rows - 0.5])  # pixel centres, y up
    inside = (
        (xy[:, 0] > box.x0 + 1)
        & (xy[:, 0] < box.x1 - 1)
        & (xy[:, 1] > box.y0 + 1)
        & (xy[:, 1] < box.y1 - 1)
    )
    return xy[inside]


def _distance_to_polyline(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance (n,) of each point (n, 2) to the polyline through ``vertices`` (K, 2)."""
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    rel = points[:, None, :] - a[None]
    s = np.clip((rel * ab).sum(axis=2) / np.maximum((ab * ab).sum(axis=1), 1e-12), 0, 1)
    return np.linalg.norm(rel - s[:, :, None] * ab[None], axis=2).min(axis=1)


def _channel_columns(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """The weights channel's keys and values, read with the rig layer only."""
    doc = load(path)
    block = doc.json["meshes"][0]["extras"]["psdbake"]
    first, count = block["targets"]["first"], block["targets"]["count"]
    (channel,) = [c for c in read_clips(doc)[0].channels if c.path == "weights"]
    return channel.input, channel.values()[:, first : first + count], count


@pytest.mark.parametrize("rig", ["finger", "morphs"])
def test_the_png_shows_each_channels_peak(baked: dict[str, Path], rig: str, tmp_path) -> None:
    view = read_bake(load(baked[rig]))
    report = load_report(baked[f"{rig}_report"])
    fig = figure(view, report=report)
    image = _render(fig, tmp_path / "plot.png")
    weights_ax, error_ax = fig.axes[0], fig.axes[1]
    times, values, count = _channel_columns(baked[rig])
    assert weights_ax.get_xlim() == (times[0], times[-1])
    assert error_ax.get_xlim() == (times[0], times[-1])
    lines = [line for line in weights_ax.get_lines() if not line.get_label().startswith("_")]
    assert [line.get_label() for line in lines] == view.target_names
    to_data = weights_ax.transData.inverted()
    y_per_pixel = np.ptp(weights_ax.get_ylim()) / weights_ax.get_window_extent().height
    for m, line in enumerate(lines):
        xy = _pixels_of(image, weights_ax, line.get_color())
        assert len(xy) > 50, f"{line.get_label()}: its colour is not in the panel"
        top = xy[xy[:, 1] == xy[:, 1].max()]
        peak = values[:, m].max()
        assert abs(to_data.transform(top)[0, 1] - peak) <= PIXELS * y_per_pixel, line.get_label()
        # each highest pixel lies on the channel's polyline (LINEAR keys), within 2 px
        keys = weights_ax.transData.transform(np.column_stack([times, values[:, m]]))
        assert _distance_to_polyline(top, keys).max() <= PIXELS, line.get_label()
    assert count == len(lines)
    # the error panel: the worst drawn frame is the report's max error, the line the tolerance
    clip = report["clips"][0]
    assert len(clip["frame_errors"]) == clip["samples"] == len(clip["frame_times"])
    assert max(clip["frame_errors"]) == clip["max_error"]
    error_line, tolerance_line = error_ax.get_lines()[:2]
    assert tolerance_line.get_ydata()[0] == report["tolerance"]
    xy = _pixels_of(image, error_ax, (0.0, 0.0, 0.0))
    top = xy[xy[:, 1] == xy[:, 1].max()]
    _, e_seen = error_ax.transData.inverted().transform(top).mean(axis=0)
    decades = np.ptp(np.log10(error_ax.get_ylim())) / error_ax.get_window_extent().height
    assert abs(np.log10(e_seen) - np.log10(clip["max_error"])) <= PIXELS * decades


def test_clip_option_and_errors(baked: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "one.png"
    ok = runner.invoke(app, ["plot", str(baked["finger"]), "-o", str(out), "--clip", "Curl"])
    assert ok.exit_code == 0, ok.output
    assert mpimg.imread(out).shape[:2] == (380, 1000)  # one 3.2 in panel + title, 100 dpi
    bad = runner.invoke(app, ["plot", str(baked["finger"]), "-o", str(out), "--clip", "Walk"])
    assert bad.exit_code == 2
    assert bad.output.strip() == "psdbake: plot: no driver curves for clip 'Walk' (clips: Curl)"
    other = runner.invoke(
        app,
        ["plot", str(baked["finger"]), "-o", str(out), "--report", str(baked["morphs_report"])],
    )
    assert other.exit_code == 2
    assert "the report is for mesh 'Limb', the file's bake is mesh 'Finger'" in other.output
    unbaked = FIXTURES / "elbow" / "elbow.glb"
    none = runner.invoke(app, ["plot", str(unbaked), "-o", str(tmp_path / "x.png")])
    assert none.exit_code == 2
    assert "no psdbake bake in this file" in none.output
    assert not (tmp_path / "x.png").exists()
    txt = runner.invoke(app, ["plot", str(baked["finger"]), "-o", str(tmp_path / "x.jpg")])
    assert txt.exit_code == 2 and "must end in .png" in txt.output


@pytest.mark.slow
def test_installed_command_and_missing_matplotlib(baked: dict[str, Path], tmp_path: Path) -> None:
    exe = shutil.which("psdbake", path=str(ROOT / ".venv" / "bin"))
    assert exe is not None
    out = tmp_path / "curves.png"
    proc = subprocess.run(
        [exe, "plot", str(baked["morphs"]), "-o", str(out), "--report",
         str(baked["morphs_report"])],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    view = read_bake(load(baked["morphs"]))
    same = _render(figure(view, report=load_report(baked["morphs_report"])), tmp_path / "a.png")
    np.testing.assert_array_equal(mpimg.imread(out)[:, :, :3], same)
    # matplotlib made unimportable: one line naming the extra, exit 2, no file
    blocked = (
        "import sys; sys.modules['matplotlib'] = None; "
        "from psdbake.app.cli import main; sys.argv[0] = 'psdbake'; main()"
    )
    missing = tmp_path / "missing.png"
    proc = subprocess.run(
        [sys.executable, "-c", blocked, "plot", str(baked["morphs"]), "-o", str(missing)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr == (
        "psdbake: plot needs matplotlib, which is not installed: pip install matplotlib "
        "(in a psdbake clone, make demo installs it)\n"
    )
    assert not missing.exists()
