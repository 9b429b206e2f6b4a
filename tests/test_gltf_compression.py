"""Required extensions, meshopt output, and re-bakes of files other tools touched (no node).

The real gltf-transform outputs (Draco, meshopt and the rest) are in test_pipelines.py; here
the same rules are checked on project files edited in memory: an unknown required
extension stops load (and every command, exit 2, naming it); a meshopt GLB written by
``output.compression: meshopt`` decodes back to the very same accessor values; the strip
finds psdbake's targets by name, narrows resampled channels, and refuses (changing nothing)
when the metadata no longer matches.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import ROOT

from psdbake.bake.write.channels import sample_existing
from psdbake.bake.write.document import read_channel, strip_bake, write_channel
from psdbake.errors import GltfError
from psdbake.gltf.accessors import read_accessor
from psdbake.gltf.compression import save_compressed
from psdbake.gltf.container import parse_glb
from psdbake.gltf.document import load, save
from psdbake.gltf.extensions import MESHOPT, UnsupportedExtensionError, check_required

GOLDENS = sorted((ROOT / "tests" / "goldens").glob("*.glb"))
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
MORPHS_BAKED = ROOT / "tests" / "goldens" / "morphs.psd.glb"
MORPHS = ROOT / "fixtures" / "morphs" / "morphs.glb"


def _requiring(src: Path, out: Path, *names: str) -> Path:
    doc = load(src)
    doc.json["extensionsUsed"] = [*doc.json.get("extensionsUsed", []), *names]
    doc.json["extensionsRequired"] = [*doc.json.get("extensionsRequired", []), *names]
    save(doc, out)
    return out


def test_unknown_required_extension_stops_load(tmp_path: Path) -> None:
    path = _requiring(ELBOW, tmp_path / "x.glb", "EXT_made_up")
    with pytest.raises(UnsupportedExtensionError) as info:
        load(path)
    message = str(info.value)
    assert "EXT_made_up" in message and "fix:" in message and str(path) in message
    assert info.value.extensions == ["EXT_made_up"]


def test_pass_through_and_optional_extensions_load(tmp_path: Path) -> None:
    required = _requiring(ELBOW, tmp_path / "a.glb", "KHR_texture_transform")
    assert load(required).json["extensionsRequired"] == ["KHR_texture_transform"]
    doc = load(ELBOW)
    doc.json["extensionsUsed"] = ["EXT_made_up"]  # optional by the spec: read as it is
    save(doc, tmp_path / "b.glb")
    assert load(tmp_path / "b.glb").decoded == []


def test_missing_decoder_names_the_package() -> None:
    gltf = {"extensionsRequired": [MESHOPT]}
    with pytest.raises(UnsupportedExtensionError, match="pip install meshopt"):
        check_required(gltf, "f.glb", {MESHOPT: False})


@pytest.mark.parametrize("path", GOLDENS, ids=[p.name for p in GOLDENS])
def test_meshopt_output_decodes_to_the_same_values(path: Path, tmp_path: Path) -> None:
    plain, packed = tmp_path / "plain.glb", tmp_path / "meshopt.glb"
    save_compressed(load(path), plain, "none")
    save_compressed(load(path), packed, "meshopt")
    gltf = json.loads(parse_glb(packed.read_bytes())[0])
    assert MESHOPT in gltf["extensionsRequired"]
    assert gltf["buffers"][1]["extensions"][MESHOPT] == {"fallback": True}
    assert packed.stat().st_size < plain.stat().st_size
    a, b = load(plain), load(packed)
    assert b.decoded == [MESHOPT] and "extensionsRequired" not in b.json
    for i in range(len(a.json["accessors"])):
        assert np.array_equal(read_accessor(a, i), read_accessor(b, i)), i


def test_meshopt_output_needs_glb(tmp_path: Path) -> None:
    with pytest.raises(GltfError, match="needs a .glb"):
        save_compressed(load(ELBOW), tmp_path / "x.gltf", "meshopt")


# ------------------------------------------------------------------------------ strip


def _baked_mesh(doc) -> int:
    return next(i for i, m in enumerate(doc.json["meshes"]) if "psdbake" in m.get("extras", {}))


def test_strip_restores_the_original_channels_exactly() -> None:
    doc, original = load(MORPHS_BAKED), load(MORPHS)
    strip_bake(doc, _baked_mesh(doc))
    for a, anim in enumerate(original.json.get("animations", [])):
        for c, ch in enumerate(anim["channels"]):
            if ch["target"]["path"] == "weights":
                want, got = read_channel(original, a, c), read_channel(doc, a, c)
                assert np.array_equal(want.times, got.times)
                assert np.array_equal(want.values, got.values)
                assert want.interpolation == got.interpolation


def _resample_weights(doc) -> int:
    """Rewrite every weights channel with a key at every midpoint too (same curve, new keys),
    as a resampling tool might; return how many channels."""
    count = 0
    for a, anim in enumerate(doc.json.get("animations", [])):
        for c, ch in enumerate(anim["channels"]):
            if ch["target"]["path"] != "weights":
                continue
            stored = read_channel(doc, a, c)
            assert stored.interpolation == "LINEAR"
            t = np.asarray(stored.times, dtype=np.float64)
            times = np.unique(np.concatenate([t, (t[1:] + t[:-1]) / 2]))
            values = sample_existing(stored, times)
            write_channel(doc, a, ch["target"]["node"], times, values, "LINEAR", c)
            count += 1
    return count


def test_strip_narrows_resampled_channels_column_by_column() -> None:
    doc, original = load(MORPHS_BAKED), load(MORPHS)
    assert _resample_weights(doc) > 0
    assert strip_bake(doc, _baked_mesh(doc)) > 0
    checked = 0
    for a, anim in enumerate(original.json.get("animations", [])):
        for c, ch in enumerate(anim["channels"]):
            if ch["target"]["path"] != "weights":
                continue
            want, got = read_channel(original, a, c), read_channel(doc, a, c)
            assert len(got.times) > len(want.times)  # the tool's keys are kept
            t = np.linspace(0.0, float(want.times[-1]) + 0.1, 997)
            gap = np.abs(sample_existing(want, t) - sample_existing(got, t)).max()
            assert gap <= 1e-6  # float32 storage of the midpoint values
            checked += 1
    assert checked


@pytest.mark.parametrize("damage", ["rename", "remove", "names_gone"])
def test_strip_refuses_a_file_whose_metadata_no_longer_matches(damage: str) -> None:
    doc = load(MORPHS_BAKED)
    m = _baked_mesh(doc)
    mesh = doc.json["meshes"][m]
    block = mesh["extras"]["psdbake"]
    first, name = block["targets"]["first"], block["targets"]["names"][0]
    if damage == "rename":
        mesh["extras"]["targetNames"][first] = "tweaked"
    elif damage == "remove":
        for prim in mesh["primitives"]:
            del prim["targets"][first]
        del mesh["extras"]["targetNames"][first]
        mesh["weights"].pop(first)
    else:
        del mesh["extras"]["targetNames"]
    before = copy.deepcopy(doc.json)
    with pytest.raises(GltfError) as info:
        strip_bake(doc, m)
    assert name in str(info.value) and "no longer matches" in str(info.value)
    assert doc.json == before  # never half-stripped


# ------------------------------------------------------------------------ the command


def _psdbake(*args: str | Path) -> subprocess.CompletedProcess:
    exe = Path(sys.executable).parent / "psdbake"
    return subprocess.run(
        [str(exe), *map(str, args)], capture_output=True, text=True, timeout=120, check=False
    )


@pytest.mark.slow
def test_every_command_refuses_an_unknown_required_extension(tmp_path: Path) -> None:
    path = _requiring(ELBOW, tmp_path / "x.glb", "EXT_made_up")
    spec = ROOT / "fixtures" / "elbow" / "elbow.psd.yaml"
    commands = {
        "inspect": ["inspect", path],
        "pose": ["pose", path, "-o", tmp_path / "p.obj"],
        "bake": ["bake", path, spec, "-o", tmp_path / "b.glb"],
        "check": ["check", path, spec],
        "diff": ["diff", ELBOW, path],
    }
    for name, args in commands.items():
        proc = _psdbake(*args)
        assert proc.returncode == 2, (name, proc.stderr)
        assert "EXT_made_up" in proc.stderr and "fix:" in proc.stderr, name
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "geometry not read" in _psdbake("inspect", path).stdout
    assert not (tmp_path / "p.obj").exists() and not (tmp_path / "b.glb").exists()


@pytest.mark.slow
def test_bake_writes_meshopt_when_asked(tmp_path: Path) -> None:
    folder = ROOT / "fixtures" / "elbow"
    spec = tmp_path / "spec.yaml"
    text = (folder / "elbow.psd.yaml").read_text()
    spec.write_text(text.replace("sculpts/", f"{folder}/sculpts/") + "\n")
    spec.write_text(_with_output(spec.read_text(), "compression: meshopt"))
    out = tmp_path / "out.glb"
    proc = _psdbake("bake", ELBOW, spec, "-o", out, "--quiet")
    assert proc.returncode == 0, proc.stderr
    gltf = json.loads(parse_glb(out.read_bytes())[0])
    assert MESHOPT in gltf["extensionsRequired"]
    again = _psdbake("bake", out, spec, "-o", tmp_path / "again.glb", "--quiet")
    assert again.returncode == 0, again.stderr
    assert "output is written uncompressed" not in again.stderr  # it is compressed again
    bad = _psdbake("bake", ELBOW, spec, "-o", tmp_path / "out.gltf")
    assert bad.returncode == 2 and "output.compression" in bad.stderr
    # A compressed input, the default spec: written uncompressed, and the note says how to
    # compress it again.
    packed = tmp_path / "packed.glb"
    save_compressed(load(ELBOW), packed, "meshopt")
    plain_spec = tmp_path / "plain.yaml"
    plain_spec.write_text(text.replace("sculpts/", f"{folder}/sculpts/"))
    plain = _psdbake("bake", packed, plain_spec, "-o", tmp_path / "plain.glb")  # the note
    assert plain.returncode == 0, plain.stderr
    assert "output is written uncompressed" in plain.stderr
    assert "gltf-transform meshopt" in plain.stderr
    assert "extensionsRequired" not in load(tmp_path / "plain.glb").json
    assert "EXT_meshopt_compression" not in (tmp_path / "plain.glb").read_bytes().decode("latin-1")


def _with_output(text: str, line: str) -> str:
    if "\noutput:" in text:
        return text.replace("\noutput:", f"\noutput:\n  {line}", 1)
    return text + f"output:\n  {line}\n"


@pytest.mark.slow
def test_rebake_of_a_damaged_bake_names_the_missing_target(tmp_path: Path) -> None:
    doc = load(MORPHS_BAKED)
    mesh = doc.json["meshes"][_baked_mesh(doc)]
    block = mesh["extras"]["psdbake"]
    name = block["targets"]["names"][1]
    mesh["extras"]["targetNames"][block["targets"]["first"] + 1] = "renamed_by_a_tool"
    damaged = tmp_path / "damaged.glb"
    save(doc, damaged)
    folder = ROOT / "fixtures" / "morphs"
    spec = tmp_path / "spec.yaml"
    spec.write_text(
        (folder / "morphs.psd.yaml").read_text().replace("sculpts/", f"{folder}/sculpts/")
    )
    out = tmp_path / "out.glb"
    proc = _psdbake("bake", damaged, spec, "-o", out)
    assert proc.returncode == 2, proc.stderr
    assert repr(name) in proc.stderr and "no longer matches" in proc.stderr
    assert not out.exists()
