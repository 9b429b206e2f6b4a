"""``psdbake preview``: the page in a real browser (headless Chromium, software WebGL2).

The page is written by the installed command and opened from a file:// URL. The test plays
the clip until it has advanced 0.1 s, pauses, and reads the meshes back from the page: three.js's
CPU-side skinning + morph evaluation (``SkinnedMesh.getVertexPosition``) of the baked mesh
must equal ``psdbake pose`` of the baked file at the same time within 1e-5 of the posed
mesh's bounding-box diagonal (three keeps keys and vertices in float32), and the LBS mesh
must equal ``psdbake pose`` of the input. At the chosen times the bake differs from LBS by
at least 50 times that, so a page that showed LBS for both would fail. The weights the page
applies and its colour map (per-vertex corrective length) are checked against numpy. No
console error or warning, no request but the page itself, a screenshot that is not blank.

Chromium comes from Debian (``make test`` installs it where it can); without it these tests
skip and say so.
"""

from __future__ import annotations

import base64
import io
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from browser import Browser, file_url, find_chromium
from conftest import MISSING_CHROMIUM
from typer.testing import CliRunner

from psdbake.app.cli import app
from psdbake.bake.curves.readback import read_bake
from psdbake.bake.pipeline import bake_file
from psdbake.gltf.container import parse_glb
from psdbake.gltf.document import load
from psdbake.rig.mesh import read_mesh

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"
TOLERANCE = 1e-5  # of the posed mesh's bounding-box diagonal
CASES = {  # rig, spec
    "finger": ("finger", "finger.psd.yaml"),
    "morphs": ("morphs", "morphs.psd.yaml"),  # widened channel, the file's own morphs
    "elbow_wpsd": ("elbow", "elbow.wpsd.yaml"),
    "chain": None,  # generated: two primitives, two clips, WPSD, written as .gltf + .bin
}
runner = CliRunner()


def _exe() -> str:
    exe = shutil.which("psdbake", path=str(ROOT / ".venv" / "bin"))
    assert exe is not None
    return exe


@pytest.fixture(scope="module")
def chromium() -> str:
    exe = find_chromium()
    if exe is None:
        pytest.skip(MISSING_CHROMIUM)
    return exe


@pytest.fixture(scope="module")
def pages(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Path]]:
    out = tmp_path_factory.mktemp("preview")
    made = {}
    for case, where in CASES.items():
        if where is None:
            from fixtures.chain import ChainCase, write_case

            small = ChainCase(vertices=2_000, primitives=2, examples=6, clip_seconds=2.0)
            files = write_case(out / case, small, kernel="wendland")
            src, spec, suffix = files["glb"], files["wpsd"], ".gltf"
        else:
            src, spec, suffix = (
                FIXTURES / where[0] / f"{where[0]}.glb",
                FIXTURES / where[0] / where[1],
                ".glb",
            )
        baked, report, page = out / f"{case}{suffix}", out / f"{case}.json", out / f"{case}.html"
        report.write_text(json.dumps(bake_file(src, spec, baked).to_json()))
        proc = subprocess.run(
            [_exe(), "preview", str(baked), "-o", str(page), "--original", str(src),
             "--report", str(report)],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.startswith(f"wrote {page} (")
        made[case] = {"input": src, "baked": baked, "report": report, "page": page}
    return made


def _pose(path: Path, clip: str, t: float, out: Path) -> np.ndarray:
    proc = subprocess.run(
        [_exe(), "pose", str(path), "-o", str(out), "--animation", clip, "--time", repr(t)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return np.load(out).astype(np.float64)


def _page_state(browser: Browser) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    baked = np.asarray(browser.evaluate("psdbake.positions('baked')")).reshape(-1, 3)
    lbs = np.asarray(browser.evaluate("psdbake.positions('original')")).reshape(-1, 3)
    weights = np.asarray(browser.evaluate("psdbake.weights()"))
    magnitudes = np.asarray(browser.evaluate("psdbake.magnitudes()"))
    return baked, lbs, weights, magnitudes


def _check_frame(case: dict[str, Path], clip: str, t: float, got, tmp: Path) -> float:
    """Asserts the page's state at clip time t; returns bake-vs-LBS distance / diagonal."""
    baked, lbs, weights, magnitudes = got
    want = _pose(case["baked"], clip, t, tmp / "baked.npy")
    want_lbs = _pose(case["input"], clip, t, tmp / "lbs.npy")
    diagonal = float(np.linalg.norm(np.ptp(want, axis=0)))
    assert baked.shape == want.shape
    assert np.abs(baked - want).max() <= TOLERANCE * diagonal, f"baked mesh at t={t}"
    assert np.abs(lbs - want_lbs).max() <= TOLERANCE * diagonal, f"LBS mesh at t={t}"
    view = read_bake(load(case["baked"]))
    curves = view.curves_of(clip)
    expected = np.array([c.sample(np.array([t]))[0] for c in curves])
    np.testing.assert_allclose(weights, expected, atol=1e-6, rtol=0)
    mesh = read_mesh(load(case["baked"]), view.mesh_index)
    targets = np.stack([mesh.targets[c.target_index]["POSITION"] for c in curves])
    corrective = np.einsum("m,mvk->vk", expected, targets)
    scale = np.linalg.norm(targets, axis=2).max()
    np.testing.assert_allclose(magnitudes, np.linalg.norm(corrective, axis=1), atol=1e-6 * scale)
    return float(np.linalg.norm(want - want_lbs, axis=1).max() / diagonal)


def _not_blank(png: bytes, rect: list[float]) -> None:
    """The WebGL canvas (``rect``: left, top, width, height in CSS px) shows a scene."""
    mpimg = pytest.importorskip("matplotlib.image", reason="the screenshot check reads PNGs")

    image = mpimg.imread(io.BytesIO(png))[:, :, :3]
    assert image.shape[:2] == (800, 1280)
    left, top, width, height = (int(round(v)) for v in rect)
    assert width > 600 and height > 300
    scene = image[top : top + height, left : left + width]
    background = np.array([0xF2, 0xF3, 0xF5]) / 255
    drawn = np.linalg.norm(scene - background, axis=2) > 0.05
    assert drawn.mean() > 0.02, f"only {drawn.mean():.1%} of the canvas differs from the background"
    assert len(np.unique((scene * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50


@pytest.mark.parametrize("name", list(CASES))
def test_page_in_chromium_matches_psdbake_pose(
    chromium: str, pages: dict[str, dict[str, Path]], name: str, tmp_path: Path
) -> None:
    case = pages[name]
    view = read_bake(load(case["baked"]))
    clip = view.clips()[-1]
    with Browser(chromium) as browser:
        browser.open(file_url(case["page"]))
        browser.evaluate("psdbake.ready.then(() => true)")
        assert browser.evaluate("psdbake.clips()") == view.clips()
        browser.evaluate(f"psdbake.selectClip({clip!r})")
        start = browser.evaluate("psdbake.time()")
        browser.evaluate("psdbake.play()")
        deadline = time.monotonic() + 30  # software rendering on a shared CPU: frames are slow
        while browser.evaluate("psdbake.time()") < start + 0.1 and time.monotonic() < deadline:
            time.sleep(0.1)
        played = browser.evaluate("psdbake.pause()")
        assert played > start + 0.1, "the clip did not play"
        apart = [_check_frame(case, clip, played, _page_state(browser), tmp_path)]
        # the time where the largest driver weight peaks, and the clip's end
        peak_t, _ = max((c.peak() for c in view.curves_of(clip)), key=lambda p: p[1])
        end = float(view.curves_of(clip)[0].times[-1])
        for t in (peak_t, end):
            t = browser.evaluate(f"psdbake.seek({t!r})")
            apart.append(_check_frame(case, clip, t, _page_state(browser), tmp_path))
        # the bake moves the mesh far more than the tolerance: the check can tell them apart
        assert max(apart) > 50 * TOLERANCE
        browser.evaluate(f"psdbake.seek({peak_t!r})")
        time.sleep(0.3)  # a frame is drawn on the next animation frame
        rect = browser.evaluate(
            "(() => { const r = document.getElementById('scene').getBoundingClientRect();"
            " return [r.left, r.top, r.width, r.height]; })()"
        )
        _not_blank(browser.screenshot(), rect)
        requests = browser.requests()
        problems = browser.problems()
    assert requests == [file_url(case["page"])], requests
    assert problems == []


def test_page_without_original_holds_psdbake_targets_at_zero(
    chromium: str, pages: dict[str, dict[str, Path]], tmp_path: Path
) -> None:
    case = pages["morphs"]
    page = tmp_path / "plain.html"
    result = runner.invoke(app, ["preview", str(case["baked"]), "-o", str(page)])
    assert result.exit_code == 0, result.output
    (clip,) = read_bake(load(case["baked"])).clips()
    with Browser(chromium) as browser:
        browser.open(file_url(page))
        browser.evaluate("psdbake.ready.then(() => true)")
        t = browser.evaluate("psdbake.seek(0.75)")
        apart = _check_frame(case, clip, t, _page_state(browser), tmp_path)
        # overlay: both meshes in place, LBS drawn as wireframe; the bake is unchanged
        browser.evaluate(
            "(() => { const r = document.querySelector('input[value=overlay]');"
            " r.checked = true; r.dispatchEvent(new Event('change')); })()"
        )
        layout = browser.evaluate(
            "(() => { const m = psdbakePage.models(); return [m.baked.holder.position.length(),"
            " m.original.model.holder.position.length(),"
            " m.original.model.meshes.every((x) => x.material.wireframe)]; })()"
        )
        assert layout == [0, 0, True]
        _check_frame(case, clip, t, _page_state(browser), tmp_path)
        # one slider per psdbake target; moving one poses that weight by hand
        names = browser.evaluate(
            "Array.from(document.querySelectorAll('#sliders input')).map((s) => s.title)"
        )
        assert names == read_bake(load(case["baked"])).target_names
        before = browser.evaluate("psdbake.weights()")
        browser.evaluate(
            "(() => { const s = document.querySelectorAll('#sliders input')[1];"
            " s.value = '0.625'; s.dispatchEvent(new Event('input')); })()"
        )
        after = browser.evaluate("psdbake.weights()")
        assert after == [before[0], 0.625, *before[2:]]
        assert browser.evaluate("document.getElementById('hand').checked") is True
        problems = browser.problems()
    assert apart > 100 * TOLERANCE
    assert problems == []


def _embedded_json(page: Path, element: str) -> str:
    text = page.read_text(encoding="utf-8")
    start = text.index(f'id="{element}">') + len(f'id="{element}">')
    return text[start : text.index("</script>", start)]


def test_page_is_one_file_that_fetches_nothing(pages: dict[str, dict[str, Path]]) -> None:
    case = pages["finger"]
    text = case["page"].read_text(encoding="utf-8")
    assert "default-src 'none'" in text and "connect-src data: blob:" in text
    assert not re.search(r"<(script|link|img|iframe)[^>]*\s(src|href)=", text)
    assert "Copyright 2010-2026 Three.js Authors" in text  # the vendored licence header
    glb = base64.b64decode(_embedded_json(case["page"], "glb-baked"))
    gltf = json.loads(parse_glb(glb)[0])
    assert not {"materials", "images", "textures", "samplers"} & set(gltf)
    targets = gltf["meshes"][0]["extras"]["psdbake"]["targets"]
    assert targets["count"] == 4 + (targets["constant"] != "")  # weights: unit
    data = json.loads(_embedded_json(case["page"], "psdbake-data"))
    report = json.loads(case["report"].read_text())
    (row,) = data["clipErrors"]["rows"]
    assert row[0] == "Curl" and row[2] == f"{report['clips'][0]['max_error']:.3g}"
    assert data["targets"] == read_bake(load(case["baked"])).target_names


def test_preview_input_errors(pages: dict[str, dict[str, Path]], tmp_path: Path) -> None:
    case = pages["finger"]
    out = tmp_path / "p.html"
    cases = [
        (["preview", str(case["baked"]), "-o", str(tmp_path / "p.txt")], "must end in .html"),
        (["preview", str(case["input"]), "-o", str(out)], "no psdbake bake in this file"),
        (
            ["preview", str(case["baked"]), "-o", str(out), "--original",
             str(FIXTURES / "elbow" / "elbow.glb")],
            "--original mesh 0 has 960 vertices, the baked mesh 'Finger' has 576",
        ),
        (
            ["preview", str(case["baked"]), "-o", str(out), "--report",
             str(pages["morphs"]["report"])],
            "the report is for mesh 'Limb', the file's bake is mesh 'Finger'",
        ),
        (["preview", str(case["baked"]), "-o", str(tmp_path / "no" / "p.html")], "does not exist"),
    ]  # fmt: skip
    for args, message in cases:
        result = runner.invoke(app, args)
        assert result.exit_code == 2, (args, result.output)
        assert message in result.output and result.output.count("\n") == 1, result.output
    assert not out.exists()
