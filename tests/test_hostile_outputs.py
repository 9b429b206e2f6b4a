"""Issue 29, writing: a bake's files are one transaction, through the installed command.

A .gltf's .bin is named by its content, so the old .gltf keeps its .bin until the new
.gltf replaces it; the output, report and depfile are staged and renamed only when all
are written; an output may not be an input; a full disk, a kill at any moment (random, or
between any two renames) leaves every file whole, old or new, and a .gltf that loads; a
manifest worker killed mid-job fails that job alone.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import unquote

import pytest

from psdbake.gltf.document import load
from tests.hostile import (
    ELBOW_DIR,
    PSDBAKE,
    Asset,
    assert_ok,
    assert_refused,
    deep_chain,
    elbow_asset,
    run,
)

pytestmark = pytest.mark.slow


@pytest.fixture
def asset(tmp_path: Path) -> Asset:
    return elbow_asset(tmp_path / "asset")


def _bin_of(gltf: Path) -> Path:
    return gltf.parent / unquote(json.loads(gltf.read_text())["buffers"][0]["uri"])


def _content(path: Path) -> bytes | None:
    """A file's bytes; a report's without its timings (they differ from run to run)."""
    if not path.exists():
        return None
    if path.suffix != ".json":
        return path.read_bytes()
    data = json.loads(path.read_text())  # a whole JSON document, or this raises
    data.pop("seconds", None)
    data.get("totals", {}).pop("seconds", None)
    return json.dumps(data, sort_keys=True).encode()


def _snapshot(*paths: Path) -> dict[Path, bytes | None]:
    return {p: _content(p) for p in paths}


def _wpsd(asset: Asset) -> Path:
    """A second spec for the same asset (WPSD): a bake whose files all differ."""
    spec = asset.folder / "elbow.wpsd.yaml"
    shutil.copy(ELBOW_DIR / "elbow.wpsd.yaml", spec)
    return spec


# ------------------------------------------------------------- outputs that are inputs
def test_report_beside_a_gltf_output_keeps_the_buffer(asset: Asset, tmp_path: Path) -> None:
    out = tmp_path / "r.gltf"
    assert_ok(asset.bake(out, "--report", str(tmp_path / "r.bin")))
    assert _bin_of(out).name != "r.bin" and load(out).buffers  # the .gltf loads
    assert json.loads((tmp_path / "r.bin").read_text())["output"] == str(out)


@pytest.mark.parametrize("option", ["--report", "--depfile"])
def test_an_output_over_an_input_is_refused(asset: Asset, tmp_path: Path, option: str) -> None:
    sculpt = asset.folder / "sculpts" / "flex_45.npy"
    for victim, word in ((asset.bin, "input file"), (sculpt, "input file"), (asset.spec, "SPEC")):
        before = victim.read_bytes()
        probe = asset.bake(tmp_path / "o.glb", option, str(victim))
        assert_refused(probe, "would overwrite", word)
        assert victim.read_bytes() == before and not (tmp_path / "o.glb").exists()


def test_input_whose_buffer_is_named_like_the_output_bin(asset: Asset, tmp_path: Path) -> None:
    """``out.gltf`` beside an input whose buffer is ``out.bin``: the new .bin is content
    named, the input's stays as it was (no --force needed)."""
    asset.bin.rename(asset.folder / "out.bin")
    asset.json["buffers"][0]["uri"] = "out.bin"
    asset.write()
    before = (asset.folder / "out.bin").read_bytes()
    assert_ok(asset.bake(asset.folder / "out.gltf"))
    assert (asset.folder / "out.bin").read_bytes() == before
    assert load(asset.gltf).buffers and load(asset.folder / "out.gltf").buffers


def test_rebake_removes_the_previous_content_named_bin(asset: Asset, tmp_path: Path) -> None:
    out = tmp_path / "o.gltf"
    assert_ok(asset.bake(out))
    first = _bin_of(out)
    assert_ok(run("bake", asset.gltf, _wpsd(asset), "-o", out, "--quiet"))
    assert _bin_of(out) != first and not first.exists() and _bin_of(out).exists()


# ------------------------------------------------------------------------ full disk
@pytest.fixture
def full_disk(tmp_path: Path):
    """A 64 KiB tmpfs, filled (root only: skipped where mount is not allowed)."""
    mount = tmp_path / "full"
    mount.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mount)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()})")
    try:
        fd = os.open(mount / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, b"\0" * 4096)
        except OSError:
            pass
        finally:
            os.close(fd)
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_report_on_a_full_disk_keeps_the_previous_output(
    asset: Asset, tmp_path: Path, full_disk: Path
) -> None:
    out, dep, report = tmp_path / "out.glb", tmp_path / "out.d", tmp_path / "r.json"
    assert_ok(asset.bake(out, "--depfile", str(dep), "--report", str(report)))
    before = _snapshot(out, dep, report)
    wpsd = _wpsd(asset)
    probe = run("bake", asset.gltf, wpsd, "-o", out, "--report", full_disk / "r.json", "-q")
    assert_refused(probe, "cannot write", "r.json")
    probe = run(
        "bake", asset.gltf, wpsd, "-o", out, "--report", report, "--depfile", full_disk / "d", "-q"
    )
    assert_refused(probe, "cannot write")
    assert _snapshot(out, dep, report) == before
    assert [p.name for p in full_disk.iterdir()] == ["filler"]  # no temporary file left


# ----------------------------------------------------------------------------- kills
_KILL_AFTER = """
import os, signal, sys
import psdbake.files as files
real, n = os.replace, int(sys.argv[1])
calls = [0]
def replace(a, b):
    if calls[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
    calls[0] += 1
    real(a, b)
files.os.replace = replace
sys.argv = ["psdbake", *sys.argv[2:]]
from psdbake.app.cli import main
main()
"""


def _outputs_consistent(out: Path, report: Path, dep: Path, old: dict, new: dict) -> None:
    """Each file old or new, whole; the .gltf loads with the .bin it names."""
    for path in (report, dep, out):
        assert _content(path) in (old[path], new[path]), path
    doc = load(out)  # a .gltf loads with the .bin it names
    assert len(doc.buffers[0]) == doc.json["buffers"][0]["byteLength"]
    leftovers = [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")]
    assert not leftovers or all(p.startswith(".") for p in leftovers)


def _two_versions(asset: Asset, tmp_path: Path, suffix: str = ".gltf"):
    out, report, dep = tmp_path / f"o{suffix}", tmp_path / "o.json", tmp_path / "o.d"
    args_new = ["bake", str(asset.gltf), str(_wpsd(asset)), "-o", str(out)]
    args_new += ["--report", str(report), "--depfile", str(dep), "--quiet"]
    assert_ok(run(*args_new, timeout=60))
    new = _snapshot(out, report, dep)
    new_bin = _bin_of(out).read_bytes() if suffix == ".gltf" else new[out]
    assert_ok(asset.bake(out, "--report", str(report), "--depfile", str(dep), timeout=60))
    old = _snapshot(out, report, dep)
    assert all(old[p] != new[p] for p in old)
    return out, report, dep, old, new, new_bin, args_new


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_kill_between_every_two_renames(asset: Asset, tmp_path: Path, suffix: str) -> None:
    out, report, dep, old, new, new_bin, args = _two_versions(asset, tmp_path, suffix)
    # the renames of one bake: (the .bin,) the .gltf or .glb, the report, the depfile
    first = 2 if suffix == ".gltf" else 1
    for n in range(first + 2):
        done = subprocess.run(
            [sys.executable, "-c", _KILL_AFTER, str(n), *args], capture_output=True, timeout=60
        )
        assert done.returncode == -signal.SIGKILL, done.stderr[-500:]
        _outputs_consistent(out, report, dep, old, new)
        renamed = [_content(p) == new[p] for p in (out, report, dep)]
        assert renamed == [n >= first, n >= first + 1, False], (n, renamed)
        assert_ok(asset.bake(out, "--report", str(report), "--depfile", str(dep), timeout=60))
    assert _snapshot(out, report, dep) == old and len(new_bin) > 0


def test_fifty_random_kills_leave_whole_files(asset: Asset, tmp_path: Path) -> None:
    out, report, dep, old, new, _, args = _two_versions(asset, tmp_path)
    start = time.monotonic()
    assert_ok(run(*args, timeout=60))
    seconds = time.monotonic() - start
    rng = random.Random(29)
    for _ in range(50):
        proc = subprocess.Popen([str(PSDBAKE), *args], stderr=subprocess.DEVNULL)
        time.sleep(rng.uniform(0.0, seconds * 1.1))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _outputs_consistent(out, report, dep, old, new)  # every file old or new, whole
        if rng.random() < 0.5:  # back to the old set half the time, so renames recur
            assert_ok(asset.bake(out, "--report", str(report), "--depfile", str(dep)))


# ------------------------------------------------------------------ manifest workers
def _descendants(pid: int) -> dict[int, int]:
    """pid -> parent pid of every process under ``pid``."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    found: dict[int, int] = {}
    frontier = [pid]
    while frontier:
        p = frontier.pop()
        for child, parent in parents.items():
            if parent == p and child not in found:
                found[child] = parent
                frontier.append(child)
    return found


def _age(pid: int) -> float:
    """Seconds since process ``pid`` started (0 when it is gone)."""
    try:
        start = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 0.0
    return uptime - start / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc to find the workers")
def test_a_killed_manifest_worker_fails_its_job_alone(asset: Asset, tmp_path: Path) -> None:
    """Eight jobs on two workers; job 2 bakes a 100k-deep chain (seconds, where the others
    take a fraction of one), and its worker is killed while it runs."""
    chain = deep_chain(tmp_path / "chain", 100_000)
    jobs = [
        {"input": str(asset.gltf), "spec": str(asset.spec), "output": str(tmp_path / f"o{i}.glb")}
        for i in range(8)
    ]
    jobs[2]["input"], jobs[2]["spec"] = str(chain.gltf), str(chain.spec)
    manifest = tmp_path / "m.yaml"
    manifest.write_text(json.dumps({"jobs": jobs}))
    proc = subprocess.Popen(
        [str(PSDBAKE), "bake", "--manifest", str(manifest), "-j", "2", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    killed = None
    deadline = time.monotonic() + 90
    while killed is None and time.monotonic() < deadline:
        tree = _descendants(proc.pid)
        workers = [p for p, parent in tree.items() if parent != proc.pid]  # under the server
        old = [p for p in workers if _age(p) > 4.0]  # the chain's worker: elbows take < 2 s
        if old:
            killed = old[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.1)
    out, err = proc.communicate(timeout=180)
    assert killed is not None
    assert proc.returncode == 1, err[-1000:]
    results = json.loads(out)
    failed = [j for j in results["jobs"] if j["status"] != "ok"]
    assert [j["index"] for j in failed] == [2], results
    assert "worker process died (killed by SIGKILL)" in failed[0]["message"]
    assert str(chain.gltf) in failed[0]["message"]
    for job in results["jobs"]:
        if job["status"] == "ok":
            assert load(job["output"]).buffers


# -------------------------------------------------------------------------- depfiles
def test_depfile_names_symlinked_sculpts_as_the_spec_gave_them(
    asset: Asset, tmp_path: Path
) -> None:
    real = asset.folder / "takes" / "flex_45_v1.npy"
    real.parent.mkdir()
    link = asset.folder / "sculpts" / "flex_45.npy"
    link.rename(real)
    link.symlink_to(real)
    dep = tmp_path / "o.d"
    assert_ok(asset.bake(tmp_path / "o.glb", "--depfile", str(dep)))
    text = dep.read_text()
    assert str(link) in text and "flex_45_v1" not in text
