"""Lossless load/save on real files: Khronos samples (../shared) and the project's fixtures.

For every model: load -> save as .glb and as .gltf in another folder -> load again. The JSON must
be equal (key order included) apart from the documented rewrites (buffers merged, bufferView
buffer/byteOffset, relative image URIs rebased), every bufferView holds the same bytes, every
accessor decodes to the same array, asset (copyright, extras, generator) is untouched, saving
is deterministic, and the Khronos validator reports the same messages as for the original
(only the info URI_GLB may appear when external images end up referenced from a GLB). All
validator runs share one node process.
"""

from __future__ import annotations

import copy
import functools
import json
import os
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES, SAMPLES, sample_files, sample_params
from gltf_validator import summarize, validate_many

from psdbake.gltf import uris
from psdbake.gltf.accessors import buffer_view_bytes, read_accessor
from psdbake.gltf.document import load, save

FIXTURE_MODELS = sorted(p for p in FIXTURES.rglob("*") if p.suffix in (".gltf", ".glb"))
MODELS = sample_files() + FIXTURE_MODELS


def _id(p: Path) -> str:
    return f"{p.parent.parent.name}/{p.parent.name}/{p.name}"


#: the samples (marked ``samples``; one skip without ../shared) and the committed fixtures
PARAMS = sample_params(sample_files(), ids=_id) + [
    pytest.param(p, id=_id(p)) for p in FIXTURE_MODELS
]


@pytest.fixture(scope="module")
def out_root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("roundtrip")


def outputs(model: Path, out_root: Path) -> dict[str, Path]:
    """Save ``model`` as .glb and .gltf into its own folder under out_root (once)."""
    folder = out_root / f"{MODELS.index(model):02d}" / "out"
    paths = {ext: folder / f"{model.stem}{ext}" for ext in (".glb", ".gltf")}
    if not folder.is_dir():
        folder.mkdir(parents=True)
        doc = load(model)
        for path in paths.values():
            save(doc, path)
    return paths


def normalized(gltf: dict, base_dir: Path) -> dict:
    """JSON with the documented save() rewrites taken out."""
    g = copy.deepcopy(gltf)
    g.pop("buffers", None)
    for view in g.get("bufferViews", []):
        view.pop("buffer", None)
        view.pop("byteOffset", None)
    for image in g.get("images", []):
        uri = image.get("uri")
        if isinstance(uri, str) and uris.is_relative_reference(uri):
            image["uri"] = os.path.normpath(os.path.abspath(uris.resolve(uri, base_dir)))
    return g


def test_the_round_trips_cover_the_fixtures_and_every_sample():
    """The parametrization below is never empty: the committed fixtures are always in it,
    and with ../shared every sample file; without it one skipped sample parameter says so."""
    committed = {FIXTURES / "elbow" / "elbow.glb", FIXTURES / "finger" / "finger.glb"}
    assert committed <= set(FIXTURE_MODELS)
    values = [p.values[0] for p in PARAMS]
    assert set(FIXTURE_MODELS) <= set(values)
    samples = [v for v in values if v not in FIXTURE_MODELS]
    if SAMPLES.is_dir():
        assert samples == sample_files() and samples, "no sample file under ../shared"
    else:
        assert samples == [None]  # the skipped placeholder


@pytest.mark.parametrize("model", PARAMS)
def test_round_trip_is_lossless(model: Path, out_root: Path):
    orig = load(model)
    expected = json.dumps(normalized(orig.json, model.parent), ensure_ascii=False)
    n_views = len(orig.json.get("bufferViews", []))
    n_acc = len(orig.json.get("accessors", []))
    orig_views = [buffer_view_bytes(orig, i) for i in range(n_views)]
    orig_arrays = [read_accessor(orig, i) for i in range(n_acc)]
    for ext, path in outputs(model, out_root).items():
        back = load(path)
        assert json.dumps(normalized(back.json, path.parent), ensure_ascii=False) == expected, ext
        assert list(back.json["asset"].items()) == list(orig.json["asset"].items())
        assert len(back.json.get("buffers", [])) == (1 if orig.json.get("buffers") else 0)
        for i in range(n_views):
            assert buffer_view_bytes(back, i) == orig_views[i], (ext, i)
        for i in range(n_acc):
            out = read_accessor(back, i)
            assert out.dtype == orig_arrays[i].dtype
            np.testing.assert_array_equal(out, orig_arrays[i], err_msg=f"{ext} accessor {i}")
        # merging keeps every offset's alignment (each source buffer starts at a multiple of 8)
        views = zip(orig.json.get("bufferViews", []), back.json.get("bufferViews", []), strict=True)
        for old, new in views:
            assert new.get("byteOffset", 0) % 8 == old.get("byteOffset", 0) % 8


@pytest.mark.parametrize("model", PARAMS)
def test_save_is_deterministic(model: Path, tmp_path: Path):
    doc = load(model)
    for folder in ("a", "b"):  # sibling folders: rebased image URIs are the same too
        (tmp_path / folder).mkdir()
        for ext in (".glb", ".gltf"):
            save(doc, tmp_path / folder / f"m{ext}")
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "b").iterdir())
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


@functools.cache
def _all_reports(out_root: Path, node_dir: Path) -> dict[Path, dict]:
    files = [p for m in MODELS for p in (m, *outputs(m, out_root).values())]
    return {p: summarize(r) for p, r in validate_many(files, node_dir).items()}


@pytest.mark.parametrize("model", PARAMS)
def test_validator_report_unchanged(model: Path, out_root: Path, node_tools: Path):
    reports = _all_reports(out_root, node_tools)
    before = reports[model.resolve()]
    for ext, path in outputs(model, out_root).items():
        after = reports[path.resolve()]
        for key in ("numErrors", "numWarnings"):
            assert after[key] == before[key], (ext, key, after["codes"], before["codes"])
        codes = after["codes"].copy()
        if ext == ".glb":
            # Images stay external files (save() does not embed them): a GLB that refers to a
            # file gets the info URI_GLB. Nothing else may change, hints included.
            del codes[("info", "URI_GLB")]
        assert codes == before["codes"], ext
