"""CLI errors: one line on stderr naming the file, exit 2, no traceback unless --debug."""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

import psdbake.app.cli
import psdbake.app.inspect
from psdbake.app.cli import app

# Runs the installed command in subprocesses: make test-fast skips this module.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
ELBOW = ROOT / "fixtures" / "elbow" / "elbow.glb"
runner = CliRunner()


def split_glb(data: bytes) -> tuple[dict, bytes]:
    (length,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(data[20 : 20 + length])
    (bin_length,) = struct.unpack_from("<I", data, 20 + length)
    return doc, data[28 + length : 28 + length + bin_length]


def glb(doc: dict, blob: bytes) -> bytes:
    sys.path.insert(0, str(ROOT))
    from fixtures.rigs import glb_bytes

    return glb_bytes(doc, blob)


def assert_one_line_error(result, *needles: str, code: int = 2) -> str:
    assert result.exit_code == code, (result.exit_code, result.output)
    err = result.stderr
    assert "Traceback" not in err and "Traceback" not in result.stdout
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("psdbake: ")
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


@pytest.fixture
def broken(tmp_path: Path) -> dict[str, Path]:
    """A set of broken inputs, each named after its problem."""
    files: dict[str, Path] = {}
    data = ELBOW.read_bytes()
    doc, blob = split_glb(data)

    files["text.glb"] = tmp_path / "text.glb"
    files["text.glb"].write_text("hello, I am not glTF")
    files["text.gltf"] = tmp_path / "text.gltf"
    files["text.gltf"].write_text("{not json")
    files["truncated.glb"] = tmp_path / "truncated.glb"
    files["truncated.glb"].write_bytes(data[: len(data) // 2])

    gltf_doc = json.loads(json.dumps(doc))
    gltf_doc["buffers"][0]["uri"] = "missing.bin"
    files["missing_bin.gltf"] = tmp_path / "missing_bin.gltf"
    files["missing_bin.gltf"].write_text(json.dumps(gltf_doc))

    bad = json.loads(json.dumps(doc))
    bad["accessors"][0]["count"] = 10**6  # POSITION reaches past its bufferView
    files["accessor.glb"] = tmp_path / "accessor.glb"
    files["accessor.glb"].write_bytes(glb(bad, blob))
    return files


@pytest.mark.parametrize(
    "name", ["text.glb", "text.gltf", "truncated.glb", "missing_bin.gltf", "accessor.glb"]
)
@pytest.mark.parametrize("command", ["inspect", "pose"])
def test_broken_files(broken: dict[str, Path], tmp_path: Path, name: str, command: str) -> None:
    args = [command, str(broken[name])]
    if command == "pose":
        args += ["-o", str(tmp_path / "out.npy")]
    line = assert_one_line_error(runner.invoke(app, args), str(broken[name]))
    if name == "missing_bin.gltf":
        assert "missing.bin" in line
    assert not (tmp_path / "out.npy").exists()


def test_missing_input_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.glb"
    assert_one_line_error(runner.invoke(app, ["inspect", str(missing)]), str(missing))


@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--mesh", "Leg"], ["Leg", "Arm", str(ELBOW)]),
        (["--mesh", "7"], ["mesh 7", str(ELBOW)]),
        (["--joint", "elbow=euler:0,0,90"], ["'elbow'", "lowerarm", str(ELBOW)]),
        (["--animation", "Wave"], ["Wave", "Flex", str(ELBOW)]),
        (["--joint", "lowerarm=euler:0,90"], ["euler:X,Y,Z", "quat:x,y,z,w"]),
        (["--joint", "lowerarm=quat:0,0,0,2"], ["not unit"]),
        (["--joint", "lowerarm"], ["NAME=ROT"]),
        (["--time", "1"], ["--animation"]),
        (["-a", "Flex", "--time", "1", "--frame", "3"], ["--time or --frame"]),
        (["-a", "Flex", "--frame", "3", "--fps", "0"], ["--fps"]),
    ],
)
def test_bad_arguments(tmp_path: Path, extra: list[str], needles: list[str]) -> None:
    out = tmp_path / "out.obj"
    result = runner.invoke(app, ["pose", str(ELBOW), "-o", str(out), *extra])
    assert_one_line_error(result, *needles)
    assert not out.exists()


def test_bad_output(tmp_path: Path) -> None:
    result = runner.invoke(app, ["pose", str(ELBOW), "-o", str(tmp_path / "x.fbx")])
    assert_one_line_error(result, "x.fbx", ".obj, .npy, .glb")
    result = runner.invoke(app, ["pose", str(ELBOW), "-o", str(tmp_path / "no" / "x.obj")])
    assert_one_line_error(result, "x.obj", "folder does not exist")


def test_usage_errors_exit_2() -> None:
    assert runner.invoke(app, ["pose", str(ELBOW)]).exit_code == 2  # no -o
    assert runner.invoke(app, ["inspect"]).exit_code == 2
    assert runner.invoke(app, ["frobnicate"]).exit_code == 2
    assert runner.invoke(app, ["pose", str(ELBOW), "-o", "x.obj", "--time", "soon"]).exit_code == 2


def test_internal_errors_are_one_line_exit_1(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*args, **kwargs):
        raise ZeroDivisionError("simulated bug")

    monkeypatch.setattr(psdbake.app.inspect, "summarize", boom)  # cli imports it when run
    result = runner.invoke(app, ["inspect", str(ELBOW)])
    line = assert_one_line_error(result, "internal error", "simulated bug", "--debug", code=1)
    assert "ZeroDivisionError" in line
    result = runner.invoke(app, ["--debug", "inspect", str(ELBOW)])
    assert isinstance(result.exception, ZeroDivisionError)


def test_debug_shows_the_traceback(broken: dict[str, Path]) -> None:
    exe = [sys.executable, "-m", "psdbake"]
    plain = subprocess.run(
        [*exe, "inspect", str(broken["truncated.glb"])], capture_output=True, text=True, check=False
    )
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert plain.stderr.count("\n") == 1
    debug = subprocess.run(
        [*exe, "--debug", "inspect", str(broken["truncated.glb"])],
        capture_output=True,
        text=True,
        check=False,
    )
    assert debug.returncode == 2  # the error's own exit code, traceback added
    assert "Traceback" in debug.stderr and "GltfError" in debug.stderr
