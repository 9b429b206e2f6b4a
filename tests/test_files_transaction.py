"""files.Transaction: staged files renamed together; a failure leaves the targets as they were."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from psdbake.errors import InputError
from psdbake.files import Transaction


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
