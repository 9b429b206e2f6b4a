"""The preview page's assets: vendored three.js matches the pinned package, ships as package
data with its licence, and nothing inlined can end its <script> element early."""

from __future__ import annotations

import hashlib
import json
import re
from importlib import resources
from pathlib import Path

from psdbake.app.preview import ASSETS, render_page

ROOT = Path(__file__).resolve().parent.parent
ASSET_DIR = resources.files("psdbake.app").joinpath("assets")


def test_assets_are_package_data_with_the_licence() -> None:
    for name in (*ASSETS, "LICENSE-three.txt", "README.md"):
        assert ASSET_DIR.joinpath(name).is_file(), name
    licence = ASSET_DIR.joinpath("LICENSE-three.txt").read_text(encoding="utf-8")
    assert licence.startswith("The MIT License") and "three.js authors" in licence


def test_vendored_bundle_is_the_recorded_build_of_the_pinned_three() -> None:
    bundle = ASSET_DIR.joinpath("three.preview.min.js").read_bytes()
    readme = ASSET_DIR.joinpath("README.md").read_text(encoding="utf-8")
    (recorded,) = re.findall(r"sha256 of the result: `([0-9a-f]{64})`", readme)
    assert hashlib.sha256(bundle).hexdigest() == recorded
    pinned = json.loads((ROOT / "tests" / "node" / "package.json").read_text())["dependencies"]
    major, minor, _ = pinned["three"].split(".")
    assert f'window.__THREE__="{minor}"' in bundle.decode("utf-8")
    assert f"three.js **{major}.{minor}.0**" in readme
    assert b"</script" not in bundle.lower()


def test_inlined_text_cannot_close_its_script_element() -> None:
    hostile = "</script><script>alert(1)</script>"
    data = {"title": hostile, "targets": [hostile]}
    page = render_page(data, b"glb", None)
    # the template's own five script elements, no more
    assert page.count("</script>") == 5
    assert "<title>&lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;</title>" in page
    start = page.index('id="psdbake-data">') + len('id="psdbake-data">')
    assert json.loads(page[start : page.index("</script>", start)]) == data
