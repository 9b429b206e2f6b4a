"""Reading a bake back (psdbake.bake.curves.readback) and ``psdbake inspect --curves``.

The curves read back must be the bake's own driver weights: at every kept key they equal the
live driver evaluation from the metadata block alone (PSD: the baked keys are exact samples
of c(x(t)) E, stored as float32, so 1e-6 absolute), and a widened channel keeps the
existing targets' columns out of psdbake's curves.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from psdbake.app.cli import app
from psdbake.bake.curves.readback import read_bake, read_bakes
from psdbake.bake.pipeline import bake_file
from psdbake.bake.write.metadata import DriverEvaluator
from psdbake.errors import InputError
from psdbake.gltf.document import load, save
from psdbake.rig.clips import read_clips, sample_clip
from psdbake.rig.skeleton import read_skeleton

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
runner = CliRunner()


@pytest.fixture(scope="module")
def baked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("curves")
    files = {}
    for rig in ("finger", "morphs"):
        files[rig] = out / f"{rig}.glb"
        bake_file(FIXTURES / rig / f"{rig}.glb", FIXTURES / rig / f"{rig}.psd.yaml", files[rig])
    return files


def _live_weights(doc, view, clip_index: int, times: np.ndarray) -> np.ndarray:
    """Target weights (T, M) from the metadata block alone at the clip's node poses."""
    block = doc.json["meshes"][view.mesh_index]["extras"]["psdbake"]
    evaluator = DriverEvaluator.from_block(block["drivers"])
    skeleton = read_skeleton(doc)
    pose = sample_clip(skeleton, read_clips(doc)[clip_index], times)
    rotations = {n: pose.rotation[:, i] for i, n in enumerate(skeleton.names)}
    translations = {n: pose.translation[:, i] for i, n in enumerate(skeleton.names)}
    node = block["nodes"][0]["index"]
    morph = pose.weights.get(node)
    if morph is not None:
        morph = morph[:, : view.first_target]  # the weights before psdbake's targets
    return evaluator.weights_from_locals(rotations, translations, morph)


@pytest.mark.parametrize("rig", ["finger", "morphs"])
def test_curves_are_the_baked_driver_weights(baked: dict[str, Path], rig: str) -> None:
    doc = load(baked[rig])
    view = read_bake(doc)
    assert view.method == "psd"
    assert len(view.curves) == len(view.target_names) * len(view.clips())
    for clip in view.clips():
        curves = view.curves_of(clip)
        times = curves[0].times
        live = _live_weights(doc, view, curves[0].clip_index, times)
        got = np.stack([c.values for c in curves], axis=1)
        np.testing.assert_allclose(got, live, atol=1e-6, rtol=0)
        # sampling between keys is the LINEAR interpolation of the keys
        mid = (times[:-1] + times[1:]) / 2
        for c in curves:
            np.testing.assert_allclose(c.sample(mid), (c.values[:-1] + c.values[1:]) / 2)


def test_widened_channel_keeps_existing_targets_out(baked: dict[str, Path]) -> None:
    doc = load(baked["morphs"])
    view = read_bake(doc)
    assert view.first_target == 2  # morphs.glb has two targets of its own
    n = len(view.target_names)  # the three examples' targets, plus unit's constant target
    assert [c.target_index for c in view.curves] == list(range(2, 2 + n))
    channel = view.curves[0].channel
    assert channel.width == 2 + n
    for m, c in enumerate(view.curves):
        np.testing.assert_array_equal(c.values, channel.values()[:, 2 + m])


def test_unbaked_and_foreign_blocks(tmp_path: Path) -> None:
    doc = load(FIXTURES / "elbow" / "elbow.glb")
    assert read_bakes(doc) == []
    with pytest.raises(InputError, match="no psdbake bake in this file"):
        read_bake(doc)
    doc.json["meshes"][0]["extras"] = {"psdbake": {"made by": "someone else"}}
    path = tmp_path / "foreign.glb"
    save(doc, path)
    with pytest.raises(InputError, match=r"foreign.glb: mesh 'Arm': .* not a psdbake metadata"):
        read_bakes(load(path))


def test_inspect_curves_table_and_json(baked: dict[str, Path]) -> None:
    doc = load(baked["finger"])
    result = runner.invoke(app, ["inspect", str(baked["finger"]), "--curves", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["psdbake_curves"] == 1
    rows = data["curves"]
    view = read_bake(doc)
    assert [r["target"] for r in rows] == view.target_names
    for row, curve in zip(rows, view.curves, strict=True):
        values = curve.values
        assert row["keys"] == values.size == curve.times.size
        assert row["min"] == pytest.approx(values.min(), abs=0)
        assert row["max"] == pytest.approx(values.max(), abs=0)
        assert row["peak_time"] == curve.times[np.argmax(values)]
        assert row["clip"] == "Curl"
    # the Curl clip passes through the fist example's pose at t = 1 s: weight 1 there
    fist = rows[view.target_names.index("psd_fist")]
    assert fist["max"] == pytest.approx(1.0, abs=1e-6)
    assert fist["peak_time"] == pytest.approx(1.0, abs=1e-6)

    table = runner.invoke(app, ["inspect", str(baked["finger"]), "--curves"])
    assert table.exit_code == 0, table.output
    for row in rows:
        assert f"{row['target']} (mesh Finger)" in table.output
    lines = [x for x in table.output.splitlines() if x.startswith("│ Curl")]
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in lines]
    assert cells == [
        [
            "Curl", "Finger", str(r["keys"]), f"{r['min']:.4g}", f"{r['max']:.4g}",
            f"{r['peak_time']:.3f} s",
        ]
        for r in rows
    ]  # fmt: skip


def test_inspect_curves_on_a_file_without_a_bake() -> None:
    path = FIXTURES / "elbow" / "elbow.glb"
    result = runner.invoke(app, ["inspect", str(path), "--curves"])
    assert result.exit_code == 0
    assert (
        result.output.strip()
        == f"{path}: no psdbake driver curves (no baked mesh with weights channels)"
    )


@pytest.mark.slow
def test_inspect_curves_through_the_installed_command(baked: dict[str, Path]) -> None:
    exe = shutil.which("psdbake", path=str(Path(__file__).parents[1] / ".venv" / "bin"))
    assert exe is not None
    proc = subprocess.run(
        [exe, "inspect", str(baked["morphs"]), "--curves", "--json"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)["curves"]
    assert [r["target"] for r in rows] == read_bake(load(baked["morphs"])).target_names
