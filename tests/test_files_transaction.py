"""files.Transaction: staged files renamed together; a failure leaves the targets as they were;
a process killed between two renames leaves a journal the next run completes (issue 29)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from psdbake.errors import InputError
from psdbake.files import Transaction, recover
from psdbake.journal import KILL_ENV, create_temp


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_commit_renames_every_staged_file(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"old a")
    with Transaction() as tx:
        tx.stage(tmp_path / "a", b"new a")
        named = tx.stage_named(tmp_path, [b"new ", b"b"], lambda h: f"b.{h[:8]}.bin")
        assert _files(tmp_path)["a"] == b"old a" and not named.exists()  # nothing yet
        assert tx.commit() == [tmp_path / "a", named]
    assert _files(tmp_path) == {"a": b"new a", named.name: b"new b"}
    assert named.name == "b.edb4e7dc.bin"  # sha256(b"new b")[:8]


def test_an_error_before_commit_leaves_everything(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"old a")
    with pytest.raises(RuntimeError), Transaction() as tx:
        tx.stage(tmp_path / "a", b"new a")
        tx.stage(tmp_path / "b", b"new b")
        raise RuntimeError("the report failed")
    assert _files(tmp_path) == {"a": b"old a"}  # no temporary file left either


def test_two_files_for_one_target_are_refused(tmp_path: Path) -> None:
    with Transaction() as tx:
        tx.stage(tmp_path / "a", b"1")
        with pytest.raises(InputError, match="same file"):
            tx.stage(tmp_path / "." / "a", b"2")
    assert _files(tmp_path) == {}


def test_a_failed_rename_puts_back_the_ones_done(tmp_path: Path, monkeypatch) -> None:
    for name in "abc":
        (tmp_path / name).write_bytes(b"old " + name.encode())
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError(5, "Input/output error")
        real(src, dst)

    tx = Transaction()
    for name in "abc":
        tx.stage(tmp_path / name, b"new " + name.encode())
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(InputError, match="Input/output error"):
        tx.commit()
    monkeypatch.setattr(os, "replace", real)
    assert _files(tmp_path) == {"a": b"old a", "b": b"old b", "c": b"old c"}


# ------------------------------------------------------------ the journal (issue 29)
# A child that commits three files a, b, c (b new, a and c replaced) and is killed by the
# test hook after its N-th rename: the journal's, then b, c, then a (the primary, last).
_CHILD = """
import sys
from pathlib import Path
from psdbake.files import Transaction
folder = Path(sys.argv[1])
with Transaction() as tx:
    for name in "abc":
        tx.stage(folder / name, b"new " + name.encode())
    tx.commit()
"""
_RECOVER = "import sys; from psdbake.files import recover; recover(sys.argv[1])"
OLD = {"a": b"old a", "c": b"old c"}
NEW = {"a": b"new a", "b": b"new b", "c": b"new c"}


def _child(code: str, folder: Path, kill: int | None) -> int:
    env = {**os.environ, KILL_ENV: str(kill)} if kill is not None else dict(os.environ)
    env.pop(KILL_ENV, None) if kill is None else None
    return subprocess.run([sys.executable, "-c", code, str(folder)], env=env).returncode


def _killed_commit(folder: Path, n: int) -> None:
    for name, data in OLD.items():
        (folder / name).write_bytes(data)
    assert _child(_CHILD, folder, n) == -signal.SIGKILL


def _whole(folder: Path) -> dict[str, bytes]:
    """The targets, each old or new; the primary ``a`` new only if all are."""
    files = {k: v for k, v in _files(folder).items() if not k.startswith(".")}
    for name, data in files.items():
        assert data in (OLD.get(name), NEW[name]), name
    if files["a"] == NEW["a"]:
        assert files == NEW
    return files


@pytest.mark.parametrize("n", range(5))
def test_a_kill_between_two_renames_is_rolled_forward(tmp_path: Path, n: int) -> None:
    _killed_commit(tmp_path, n)
    _whole(tmp_path)
    assert (tmp_path / ".a.psdbake-journal").exists() == (n >= 1)
    recover(tmp_path / "a", [tmp_path / "b", tmp_path / "c"])
    assert _files(tmp_path) == (NEW if n >= 1 else OLD)  # no temporary file, no journal


def test_a_killed_recovery_goes_on_where_it_stopped(tmp_path: Path) -> None:
    _killed_commit(tmp_path, 1)  # journaled, nothing renamed: recovery renames b, c, a
    for k in range(3):
        assert _child(_RECOVER, tmp_path / "a", k) == -signal.SIGKILL
        _whole(tmp_path)
    assert _child(_RECOVER, tmp_path / "a", None) == 0
    assert _child(_RECOVER, tmp_path / "a", None) == 0  # nothing left to do
    assert _files(tmp_path) == NEW


def test_a_journal_whose_staged_file_is_gone_is_rolled_back(tmp_path: Path) -> None:
    _killed_commit(tmp_path, 2)  # b renamed; c and a still staged
    staged = json.loads((tmp_path / ".a.psdbake-journal").read_text())["files"]
    assert [Path(e["target"]).name for e in staged] == ["b", "c", "a"]
    (tmp_path / staged[1]["staged"]).unlink()  # a cleaner removed c's temporary file
    assert _child(_RECOVER, tmp_path / "a", 1) == -signal.SIGKILL  # after "back" is written
    assert json.loads((tmp_path / ".a.psdbake-journal").read_text())["direction"] == "back"
    recover(tmp_path / "a")
    assert _files(tmp_path) == OLD  # b had no previous version: removed


def test_a_journal_that_is_not_one_is_exit_2(tmp_path: Path) -> None:
    (tmp_path / "a").write_bytes(b"old a")
    (tmp_path / ".a.psdbake-journal").write_text('{"psdbake_journal": 1}')
    with pytest.raises(InputError, match="not a psdbake commit journal") as error:
        recover(tmp_path / "a")
    assert error.value.exit_code == 2 and ".a.psdbake-journal" in str(error.value)
    with pytest.raises(InputError, match="not a psdbake commit journal"), Transaction() as tx:
        tx.stage(tmp_path / "a", b"new a")
        tx.commit()
    assert _files(tmp_path)["a"] == b"old a" and len(_files(tmp_path)) == 2  # no temp left


def test_only_dead_writers_temporary_files_are_removed(tmp_path: Path) -> None:
    dead = "from pathlib import Path; from psdbake.journal import create_temp\n"
    dead += "import sys, os, signal; create_temp(Path(sys.argv[1]), 'a')\n"
    dead += "os.kill(os.getpid(), signal.SIGKILL)"
    assert _child(dead, tmp_path, None) == -signal.SIGKILL
    live, fd = create_temp(tmp_path, "a")
    other, fd2 = create_temp(tmp_path, "z")  # not a target: not looked at
    os.close(fd2)
    assert len(_files(tmp_path)) == 3
    recover(tmp_path / "a")
    assert sorted(_files(tmp_path)) == sorted([live.name, other.name])
    os.close(fd)


def test_concurrent_commits_to_one_output_are_each_whole(tmp_path: Path) -> None:
    """Eight threads commit {a, b, c} with their own bytes: the final set is one of them."""
    errors: list[Exception] = []

    def commit(k: int) -> None:
        try:
            with Transaction() as tx:
                for name in "abc":
                    tx.stage(tmp_path / name, f"{k} {name}".encode() * (k + 1))
                tx.commit()
        except Exception as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=commit, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    files = _files(tmp_path)
    k = int(files["a"].split()[0])
    assert files == {n: f"{k} {n}".encode() * (k + 1) for n in "abc"}


def test_a_planted_journal_reaches_no_file_outside_its_folder(tmp_path: Path) -> None:
    """A journal psdbake would not write (a file to remove outside the journal's folder, a
    staged file away from its target) is refused whole: nothing renamed or removed."""
    out, victim = tmp_path / "out", tmp_path / "victim"
    out.mkdir()
    victim.write_bytes(b"keep")
    (out / "a").write_bytes(b"old a")
    (out / ".a.0123456789ab.tmp").write_bytes(b"new a")
    entry = {"staged": ".a.0123456789ab.tmp", "target": "a", "inode": None}
    entry |= {"backup": ".a.0123456789ab.psdbake-old", "previous": None}
    good = {"psdbake_journal": 1, "direction": "forward", "files": [entry], "obsolete": []}
    bad = [
        {**good, "obsolete": ["../victim"]},
        {**good, "files": [{**entry, "staged": "../victim"}]},
        {**good, "files": [{**entry, "backup": "../.a.0123456789ab.psdbake-old"}]},
        {**good, "files": [{**entry, "inode": "x"}]},
        {**good, "files": [{**entry, "staged": ".a\x00.0123456789ab.tmp"}]},  # ValueError
    ]
    for data in bad:
        (out / ".a.psdbake-journal").write_text(json.dumps(data))
        with pytest.raises(InputError, match="not a psdbake commit journal"):
            recover(out / "a")
        assert victim.read_bytes() == b"keep" and (out / "a").read_bytes() == b"old a"
    st = os.stat(out / "a")  # the same, as psdbake writes it: a's inode as it found it
    good["files"][0]["previous"] = [st.st_dev, st.st_ino]
    (out / ".a.psdbake-journal").write_text(json.dumps(good))
    recover(out / "a")
    assert _files(out) == {"a": b"new a"} and victim.read_bytes() == b"keep"


def test_a_target_written_since_the_kill_is_left_as_it_is(tmp_path: Path) -> None:
    """Recovery renames a staged file only over the version the killed run saw (or its own):
    a file someone wrote after the kill is newer than either set and stays."""
    _killed_commit(tmp_path, 2)  # b renamed; c and a still staged
    (tmp_path / "c").unlink()
    (tmp_path / "c").write_bytes(b"written since")
    recover(tmp_path / "a")
    assert _files(tmp_path) == {**NEW, "c": b"written since"}  # no journal, no temp left


def test_targets_through_a_symlinked_folder_are_committed(tmp_path: Path) -> None:
    """`-o link/a` with `link` a symlinked folder and `link/../r/b` (a report beside it as
    text, elsewhere on disk): the journal names the real files, the commit writes both."""
    (tmp_path / "phys" / "sub").mkdir(parents=True)
    (tmp_path / "phys" / "r").mkdir()
    (tmp_path / "r").mkdir()  # what `link/../r` means as text: not where it resolves
    (tmp_path / "link").symlink_to(tmp_path / "phys" / "sub")
    (tmp_path / "phys" / "sub" / "a").write_bytes(b"old a")
    with Transaction() as tx:
        tx.stage(tmp_path / "link" / "../r/b", b"new b")
        tx.stage(tmp_path / "link" / "a", b"new a")
        tx.commit()
    assert _files(tmp_path / "phys" / "sub") == {"a": b"new a"}
    assert _files(tmp_path / "phys" / "r") == {"b": b"new b"}
    assert _files(tmp_path / "r") == {}


def test_a_folder_named_like_a_temporary_file_is_left_alone(tmp_path: Path) -> None:
    """The stale-file cleaner removes dead writers' regular files only: a folder with a
    temporary file's name is no crash (it was an IsADirectoryError, exit 1)."""
    (tmp_path / ".a.0123456789ab.tmp").mkdir()
    (tmp_path / "a").write_bytes(b"old a")
    recover(tmp_path / "a", [tmp_path / "b"])
    with Transaction() as tx:
        tx.stage(tmp_path / "a", b"new a")
        tx.stage(tmp_path / "b", b"new b")
        tx.commit()
    assert (tmp_path / ".a.0123456789ab.tmp").is_dir()
    assert (tmp_path / "a").read_bytes() == b"new a" and (tmp_path / "b").read_bytes() == b"new b"
