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
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import pytest

from psdbake.errors import InputError
from psdbake.files import recover
from psdbake.gltf.document import load
from psdbake.journal import KILL_ENV, KILL_TIMER_ENV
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
def _set(out: Path, report: Path, dep: Path) -> dict[str, bytes | None]:
    """The set of one bake: the output, the .bin a .gltf names, the report, the depfile."""
    found = {"out": _content(out), "report": _content(report), "dep": _content(dep)}
    found["bin"] = _bin_of(out).read_bytes() if out.suffix == ".gltf" else None
    return found


def _raw(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def _restore(folder: Path, raw: dict[str, bytes]) -> None:
    """Put back a folder's files exactly as ``raw`` holds them (no other file left)."""
    for p in folder.iterdir():
        if p.is_file():
            p.unlink()
    for name, data in raw.items():
        (folder / name).write_bytes(data)


def _each_whole(out: Path, report: Path, dep: Path, old: dict, new: dict) -> None:
    """After a kill: each file old or new, whole; the .gltf loads with the .bin it names;
    the output, renamed last, new only if every file is."""
    now = {"out": _content(out), "report": _content(report), "dep": _content(dep)}
    for key, data in now.items():
        assert data in (old[key], new[key]), key
    doc = load(out)
    assert len(doc.buffers[0]) == doc.json["buffers"][0]["byteLength"]
    if now["out"] == new["out"]:
        assert _set(out, report, dep) == new


def _recovered(out: Path, report: Path, dep: Path, old: dict, new: dict) -> dict:
    """After the recovery: the set all old or all new, and no other file in the folder
    (no temporary file, no journal, no backup, no unused .bin)."""
    found = _set(out, report, dep)
    assert found in (old, new), {k: found[k] == new[k] for k in found}
    names = {out.name, report.name, dep.name} | ({_bin_of(out).name} if found["bin"] else set())
    assert {p.name for p in out.parent.iterdir() if p.is_file()} == names
    return found


def _recover(out: Path, report: Path, dep: Path, kill: int | None = None) -> int:
    """The recovery path alone (what the next bake of ``out`` runs first), in a child."""
    env = {k: v for k, v in os.environ.items() if k != KILL_ENV}
    if kill is not None:
        env[KILL_ENV] = str(kill)
    code = "import sys; from psdbake.files import recover; recover(sys.argv[1], sys.argv[2:])"
    args = [sys.executable, "-c", code, str(out), str(report), str(dep)]
    return subprocess.run(args, env=env, timeout=30).returncode


@dataclass
class Versions:
    """One output kind baked twice into ``folder``: the WPSD set (new), then the PSD set
    (old, left in place); ``raw_old`` the folder's files then, ``args`` the new bake."""

    files: tuple[Path, Path, Path]  # the output, its report, its depfile
    old: dict
    new: dict
    raw_old: dict[str, bytes]
    args: list[str]
    seconds: float  # the new bake's wall time

    def reset(self) -> None:
        _restore(self.files[0].parent, self.raw_old)


@pytest.fixture(scope="module")
def versions(tmp_path_factory) -> dict[str, Versions]:
    """For ``.gltf`` and ``.glb``, made once for the kill tests (each resets the folder)."""
    root = tmp_path_factory.mktemp("versions")
    asset = elbow_asset(root / "asset")
    made = {}
    for suffix in (".gltf", ".glb"):
        folder = root / suffix[1:]
        folder.mkdir()
        out, report, dep = folder / f"o{suffix}", folder / "o.json", folder / "o.d"
        args = [str(PSDBAKE), "bake", str(asset.gltf), str(_wpsd(asset)), "-o", str(out)]
        args += ["--report", str(report), "--depfile", str(dep), "--quiet"]
        start = time.monotonic()
        assert_ok(run(*args[1:], timeout=60))
        seconds = time.monotonic() - start
        new = _set(out, report, dep)
        assert_ok(asset.bake(out, "--report", str(report), "--depfile", str(dep), timeout=60))
        old = _set(out, report, dep)
        assert all(old[k] != new[k] for k in ("out", "report", "dep"))
        made[suffix] = Versions((out, report, dep), old, new, _raw(folder), args, seconds)
    return made


def _killed(args: list[str], n: int) -> None:
    done = subprocess.run(args, env={**os.environ, KILL_ENV: str(n)}, capture_output=True)
    assert done.returncode == -signal.SIGKILL, done.stderr[-500:]


@pytest.mark.parametrize("suffix", [".gltf", ".glb"])
def test_kill_between_every_two_renames(versions: dict[str, Versions], suffix: str) -> None:
    """A bake killed after its n-th rename (the journal's, then the .bin, the report, the
    depfile, the output last), for every n; then recovery, itself killed before and after
    each of its renames, and run again: the set all new once the journal was in place, else
    all old. The next bake of the output completes the set first."""
    v = versions[suffix]
    v.reset()
    files, old, new = v.files, v.old, v.new
    renames = 5 if suffix == ".gltf" else 4
    for n in range(renames + 1):
        _killed(v.args, n)
        _each_whole(*files, old, new)
        # recoveries killed before their first rename, then after it, one per rename left
        for k in [0] + [1] * (renames - n) if n else []:
            assert _recover(*files, kill=k) == -signal.SIGKILL
            _each_whole(*files, old, new)
        assert _recover(*files) == 0
        assert _recovered(*files, old, new) == (new if n else old), n
        v.reset()
    _killed(v.args, 2)  # then the next bake (of the old set): completes the new set first
    old_args = [*v.args[:3], str(files[0].parent.parent / "asset" / "elbow.psd.yaml")]
    done = subprocess.run([*old_args, *v.args[4:-1]], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-500:]
    assert "completed the commit of a killed run first" in done.stderr
    assert _recovered(*files, old, new) == old


#: the random kills' moments: up to this long after the bake's first temporary file (its
#: write phase, first temporary file to exit, measured 10-40 ms on the elbow)
KILL_WINDOW_S = 0.03


def _random_kills(v: Versions, seed: int, kills: int) -> dict[str, int]:
    """``kills`` SIGKILLs of the new bake at seeded random moments of its write phase
    (``PSDBAKE_TEST_KILL_AFTER_SECONDS``); returns how many of them left staged files
    (temporary files, no journal), a journal, or the bake done (killed at its exit)."""
    rng = random.Random(seed)
    seen = {"staged": 0, "journal": 0, "done": 0}
    for _ in range(kills):
        env = {**os.environ, KILL_TIMER_ENV: f"{rng.uniform(0.0, KILL_WINDOW_S):.4f}"}
        done = subprocess.run(v.args, env=env, capture_output=True)
        assert done.returncode in (0, -signal.SIGKILL), done.stderr[-500:]
        _each_whole(*v.files, v.old, v.new)
        names = os.listdir(v.files[0].parent)
        journal = any(n.endswith(".psdbake-journal") for n in names)
        seen["journal"] += journal
        seen["staged"] += not journal and any(n.endswith(".tmp") for n in names)
        recover(v.files[0], v.files[1:])
        found = _recovered(*v.files, v.old, v.new)
        seen["done"] += found == v.new and not journal
        if found == v.new or rng.random() < 0.5:
            v.reset()
    return seen


def test_fifty_random_kills_leave_one_set(versions: dict[str, Versions]) -> None:
    """25 SIGKILLs per output kind (50 in all; the two kinds side by side, one per core) at
    seeded random moments of the bake's write phase (staging, journal, renames, clean-up):
    every file whole after each kill, and after the recovery the set all old or all new,
    nothing else left."""
    kinds = [versions[".gltf"], versions[".glb"]]
    errors: list[Exception] = []
    seen: list[dict[str, int]] = []

    def stream(v: Versions, seed: int) -> None:
        try:
            v.reset()
            seen.append(_random_kills(v, seed, 25))
        except Exception as exc:  # noqa: BLE001 - raised in the test below
            errors.append(exc)

    threads = [threading.Thread(target=stream, args=(v, 29 + k)) for k, v in enumerate(kinds)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    print("random kills:", seen)  # measured: see the report of issue 29
    assert sum(k["staged"] + k["journal"] for k in seen) > 0  # some fell inside the commit


def test_concurrent_bakes_of_one_output_leave_one_whole_set(
    versions: dict[str, Versions],
) -> None:
    """Four bakes (two PSD, two WPSD) of one .gltf with its report and depfile at once:
    the set left is one bake's, whole, and nothing else is left."""
    v = versions[".gltf"]
    v.reset()
    old_args = [*v.args[:3], str(v.files[0].parent.parent / "asset" / "elbow.psd.yaml")]
    procs = [
        subprocess.Popen(a, stderr=subprocess.PIPE) for a in [v.args, old_args + v.args[4:]] * 2
    ]
    for proc in procs:
        assert proc.wait(timeout=120) == 0, proc.stderr.read()[-500:] if proc.stderr else ""
    _recovered(*v.files, v.old, v.new)


@pytest.fixture
def read_only_view(tmp_path: Path):
    """``view(folder)``: a read-only bind mount of ``folder`` (root only: skipped where
    mount is not allowed)."""
    mounts: list[Path] = []

    def view(folder: Path) -> Path:
        target = tmp_path / f"ro{len(mounts)}"
        target.mkdir()
        for args in (["--bind", str(folder)], ["-o", "remount,bind,ro"]):
            done = subprocess.run(["mount", *args, str(target)], capture_output=True)
            if done.returncode != 0:
                pytest.skip(f"cannot bind-mount read-only here ({done.stderr.decode().strip()})")
            mounts.append(target) if args[0] == "--bind" else None
        return target

    yield view
    for target in mounts:
        subprocess.run(["umount", "-l", str(target)], check=False)


def test_a_journal_in_a_read_only_folder(versions: dict[str, Versions], read_only_view):
    """A killed bake's journal, then the folder made read-only: a reader still reads the
    old .gltf with its .bin; the next bake and the recovery are exit 2 naming the problem,
    and change nothing; once the folder is writable again the next bake completes it."""
    v = versions[".gltf"]
    v.reset()
    _killed(v.args, 3)  # the .bin and the report renamed, the journal in place
    before = _raw(v.files[0].parent)
    ro = read_only_view(v.files[0].parent)
    files = tuple(ro / p.name for p in v.files)
    assert_ok(run("inspect", files[0]))
    probe = run("bake", *v.args[2:4], "-o", files[0], "--report", files[1], "--quiet")
    assert_refused(probe, "not writable")
    with pytest.raises(InputError, match="cannot complete the commit") as error:
        recover(files[0])
    assert error.value.exit_code == 2 and ".o.gltf.psdbake-journal" in str(error.value)
    assert _raw(v.files[0].parent) == before
    assert_ok(run(*v.args[1:]))
    assert _recovered(*v.files, v.old, v.new) == v.new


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
