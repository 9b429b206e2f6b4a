"""The probe harness of issue 29: the installed ``psdbake`` under a 4 GiB address-space cap
and a timeout, its peak memory measured, on the fixture elbow and its mutations.

:func:`run` starts the console script beside this interpreter (``.venv/bin/psdbake``) with
``RLIMIT_AS`` set in it, through a small parent that forks it and reads its own peak
resident set from ``os.wait4`` (see ``_PARENT``), and kills both at the timeout.
:func:`elbow_asset` copies the elbow into a folder as ``elbow.gltf`` + ``elbow.bin`` + spec
+ sculpts, for mutations.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from psdbake.gltf.document import load, save

ROOT = Path(__file__).resolve().parent.parent
ELBOW_DIR = ROOT / "fixtures" / "elbow"
PSDBAKE = Path(sys.executable).parent / "psdbake"
#: the address-space cap of every probe (issue 29), and its time limit
AS_LIMIT = 4 * 2**30
TIMEOUT = 10.0
#: the memory goal for inputs under 1 MB
RSS_GOAL_MB = 500


@dataclass
class Probe:
    code: int
    stdout: str
    stderr: str
    seconds: float
    rss_mb: float
    timed_out: bool
    cpu_seconds: float = 0.0

    def lines(self) -> list[str]:
        return [line for line in self.stderr.splitlines() if line.strip()]


# The probe's own parent: a small Python that forks the psdbake process, sets the limits
# in it, waits for it and writes its rusage to a pipe. Measured from the test process
# itself, ru_maxrss would carry the test process's own size: Linux keeps the larger of a
# process's peak and the peak of the memory it had before exec, and a child forked from a
# 300 MB pytest starts with 300 MB. Forked from this small parent it starts at ~10 MB.
_PARENT = """
import os, resource, signal, sys
limit, fd = int(sys.argv[1]), int(sys.argv[2])
pid = os.fork()
if pid == 0:
    os.close(fd)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
    os.execv(sys.argv[3], sys.argv[3:])
_, status, usage = os.wait4(pid, 0)
os.write(fd, f"{status} {usage.ru_maxrss} {usage.ru_utime + usage.ru_stime}".encode())
"""


@dataclass
class _Usage:
    ru_maxrss: float  # KiB, as getrusage gives it
    seconds: float  # CPU, user + system


def run(
    *args: str | os.PathLike[str],
    timeout: float = TIMEOUT,
    cwd: Path | None = None,
) -> Probe:
    """``psdbake *args`` bounded (see the module docstring)."""
    start = time.monotonic()
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(
        [sys.executable, "-S", "-c", _PARENT, str(AS_LIMIT), str(write_end)]
        + [str(PSDBAKE), *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=cwd,
        pass_fds=(write_end,),
        start_new_session=True,  # the timeout kills the psdbake process with its parent
    )
    os.close(write_end)
    out: dict[str, bytes] = {}
    readers = [
        threading.Thread(target=lambda k=k, f=f: out.__setitem__(k, f.read()))
        for k, f in (("out", proc.stdout), ("err", proc.stderr))
    ]
    for r in readers:
        r.start()
    killed = threading.Event()

    def kill() -> None:
        killed.set()
        os.killpg(proc.pid, signal.SIGKILL)

    timer = threading.Timer(timeout, kill)
    timer.start()
    proc.wait()
    timer.cancel()
    with os.fdopen(read_end, "rb") as fh:
        report = fh.read().split()
    if report:  # the psdbake process's own status and rusage
        proc.returncode = os.waitstatus_to_exitcode(int(report[0]))
        usage = _Usage(float(report[1]), float(report[2]))
    else:  # killed at the timeout before its parent could report
        usage = _Usage(0.0, 0.0)
    for r in readers:
        r.join()
    _log(args, proc.returncode, time.monotonic() - start, usage)
    return Probe(
        proc.returncode,
        out["out"].decode("utf-8", "replace"),
        out["err"].decode("utf-8", "replace"),
        time.monotonic() - start,
        usage.ru_maxrss / 1024,
        killed.is_set(),
        usage.seconds,
    )


def _log(args, code: int, seconds: float, usage) -> None:
    """With ``PSDBAKE_PROBE_LOG`` set, one JSON line per probe (the numbers of a report)."""
    log = os.environ.get("PSDBAKE_PROBE_LOG")
    if not log:
        return
    record = {
        "test": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0],
        "command": str(args[0]) if args else "",
        "code": code,
        "wall_s": round(seconds, 2),
        "cpu_s": round(usage.seconds, 2),
        "rss_mb": round(usage.ru_maxrss / 1024, 1),
    }
    with open(log, "a") as fh:
        fh.write(json.dumps(record) + "\n")


def assert_refused(probe: Probe, *words: str, file: str | None = None) -> str:
    """Exit 2 with one ``psdbake: FILE: ...`` line containing ``words``, in time and memory,
    no internal error; returns the line."""
    assert not probe.timed_out, f"still running after {TIMEOUT} s"
    lines = probe.lines()
    assert probe.code == 2, (probe.code, probe.stderr[-2000:])
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("psdbake: ") and "internal error" not in line, line
    for word in words:
        assert word in line, (word, line)
    if file is not None:
        assert file in line, (file, line)
    assert probe.seconds < TIMEOUT
    assert probe.rss_mb < RSS_GOAL_MB, probe.rss_mb
    return line


def assert_ok(probe: Probe) -> None:
    assert not probe.timed_out, f"still running after {TIMEOUT} s"
    assert probe.code == 0, (probe.code, probe.stderr[-2000:])
    assert "internal error" not in probe.stderr


@dataclass
class Asset:
    """The elbow as ``folder/elbow.gltf`` + ``elbow.bin``, ``elbow.psd.yaml`` and sculpts."""

    folder: Path
    gltf: Path
    bin: Path
    spec: Path
    json: dict

    def write(self) -> Path:
        self.gltf.write_text(json.dumps(self.json))
        return self.gltf

    def accessor(self, index: int) -> tuple[int, int, int]:
        """(byte offset in elbow.bin, element stride, count) of accessor ``index``."""
        acc = self.json["accessors"][index]
        view = self.json["bufferViews"][acc["bufferView"]]
        offset = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
        return offset, view.get("byteStride", 4 * width), acc["count"]

    def poke_float(self, index: int, element: int, component: int, value: float) -> None:
        """Overwrite one float32 component of accessor ``index`` in elbow.bin."""
        offset, stride, _ = self.accessor(index)
        data = bytearray(self.bin.read_bytes())
        struct.pack_into("<f", data, offset + stride * element + 4 * component, value)
        self.bin.write_bytes(bytes(data))

    def mesh_attribute(self, name: str) -> int:
        return self.json["meshes"][0]["primitives"][0]["attributes"][name]

    def bake(self, out: Path, *extra: str, timeout: float = TIMEOUT) -> Probe:
        return run("bake", self.gltf, self.spec, "-o", out, "--quiet", *extra, timeout=timeout)


def elbow_asset(folder: Path) -> Asset:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copytree(ELBOW_DIR / "sculpts", folder / "sculpts")
    spec = folder / "elbow.psd.yaml"
    shutil.copy(ELBOW_DIR / "elbow.psd.yaml", spec)
    gltf = folder / "elbow.gltf"
    save(load(ELBOW_DIR / "elbow.glb"), gltf)
    data = json.loads(gltf.read_text())
    named = folder / unquote(data["buffers"][0]["uri"])
    named.rename(folder / "elbow.bin")
    data["buffers"][0]["uri"] = "elbow.bin"
    asset = Asset(folder, gltf, folder / "elbow.bin", spec, data)
    asset.write()
    return asset


def npy_header_only(path: Path, shape: tuple[int, ...], dtype: str = "<f4") -> None:
    """A .npy file whose header says ``shape`` but which holds (next to) no data."""
    header = {"descr": dtype, "fortran_order": False, "shape": shape}
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(b"\0" * 64)


def skin_tree(folder: Path, joints: int) -> Asset:
    """The elbow plus a skin of ``joints`` joints in a random tree (each joint's parent a
    random earlier one: depth about ln(joints)), unused by the mesh."""
    asset = elbow_asset(folder)
    nodes = asset.json["nodes"]
    base = len(nodes)
    rng = np.random.default_rng(29)
    nodes += [{"name": f"j{k}", "translation": [0.0, 0.01, 0.0]} for k in range(joints)]
    for k, parent in enumerate(rng.integers(0, np.arange(1, joints)), start=1):
        nodes[base + int(parent)].setdefault("children", []).append(base + k)
    asset.json["scenes"][0]["nodes"].append(base)
    asset.json["skins"].append({"name": "big", "joints": list(range(base, base + joints))})
    asset.write()
    return asset


def deep_chain(folder: Path, depth: int) -> Asset:
    """The elbow plus a chain of ``depth`` nodes under a new scene root."""
    asset = elbow_asset(folder)
    nodes = asset.json["nodes"]
    base = len(nodes)
    nodes += [
        {"name": f"c{k}", "translation": [0.0, 0.001, 0.0], "children": [base + k + 1]}
        for k in range(depth)
    ]
    del nodes[-1]["children"]
    asset.json["scenes"][0]["nodes"].append(base)
    asset.write()
    return asset


def long_clip(asset: Asset, keys: int) -> None:
    """Replace the elbow's Flex clip with ``keys`` keys of the same flex, in clip.bin."""
    times = np.linspace(0.0, 2.0, keys, dtype=np.float32)
    angle = np.radians(120) * 0.5 * (1 - np.cos(np.pi * times / 2.0))
    quats = np.zeros((keys, 4), np.float32)
    quats[:, 2], quats[:, 3] = np.sin(angle / 2), np.cos(angle / 2)
    blob = times.tobytes() + quats.tobytes()
    (asset.folder / "clip.bin").write_bytes(blob)
    gltf = asset.json
    gltf["buffers"].append({"uri": "clip.bin", "byteLength": len(blob)})
    b, v, a = len(gltf["buffers"]) - 1, len(gltf["bufferViews"]), len(gltf["accessors"])
    gltf["bufferViews"] += [
        {"buffer": b, "byteOffset": 0, "byteLength": times.nbytes},
        {"buffer": b, "byteOffset": times.nbytes, "byteLength": quats.nbytes},
    ]
    gltf["accessors"] += [
        {"bufferView": v, "componentType": 5126, "count": keys, "type": "SCALAR"},
        {"bufferView": v + 1, "componentType": 5126, "count": keys, "type": "VEC4"},
    ]
    sampler = gltf["animations"][0]["samplers"][0]
    sampler["input"], sampler["output"] = a, a + 1
    asset.write()
