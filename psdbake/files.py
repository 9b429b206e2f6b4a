"""Writing files the way every psdbake output is written: atomically, with the user's umask,
and the files of one result as one transaction (:class:`Transaction`).

One writer for the .glb/.gltf/.bin, sculpts, reports, depfiles and starter specs:

* the data goes to a temporary file beside ``path`` (same folder, so the rename cannot
  cross file systems), is flushed and fsynced, then renamed over ``path`` with
  ``os.replace``: a reader (or a build system) sees the old file or the new one, never half
  of one, and a failed or interrupted write leaves no output behind;
* the temporary file is created with ``os.open(..., 0o666)`` so the umask applies as for a
  file made by ``open()`` (``tempfile.mkstemp`` would leave it 0600);
* an ``OSError`` becomes one input error naming the file (exit 2), raised as ``error``
  (:class:`~psdbake.errors.GltfError` for glTF output, for instance).

Data is bytes, text (written as UTF-8 with ``\\n`` line ends), or an iterable of byte
pieces written one after another, so a large GLB is streamed from views of its buffers
without being joined in memory.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterable, Mapping
from os import PathLike
from pathlib import Path

from psdbake import journal
from psdbake.errors import InputError

Data = bytes | bytearray | memoryview | str | Iterable[bytes | bytearray | memoryview]


def atomic_write(
    path: str | PathLike[str], data: Data, *, error: type[InputError] = InputError
) -> Path:
    """Write ``data`` to ``path`` atomically (see the module docstring); returns ``path``."""
    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise error(f"cannot write: the output folder does not exist ({str(folder)!r})", path=path)
    tmp: Path | None = None
    fd = -1
    try:
        tmp, fd = journal.create_temp(folder, path.name)
        _write_temp(fd, data)
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise error(f"cannot write: {exc.strerror or exc}", path=path) from None
    finally:
        if fd >= 0:
            os.close(fd)
        if tmp is not None:  # whatever stopped the write, no temporary file stays behind
            tmp.unlink(missing_ok=True)
    return path


def _write_temp(fd: int, data: Data, digest: hashlib._Hash | None = None) -> None:
    """``data`` into the new file open as ``fd``, flushed and fsynced. ``fd`` stays open
    (its ``flock`` tells a cleaner the file is alive) until the caller closes it."""
    pieces = [data.encode("utf-8")] if isinstance(data, str) else data
    if isinstance(pieces, bytes | bytearray | memoryview):
        pieces = [pieces]
    with os.fdopen(os.dup(fd), "wb") as fh:
        for piece in pieces:
            fh.write(piece)
            if digest is not None:
                digest.update(piece)
        fh.flush()
        os.fsync(fh.fileno())


class Transaction:
    """Every file of one result (a bake's .gltf + .bin, report, depfile), written first to
    temporary files beside their targets and renamed over them only when all are written.

    * A failure before :meth:`commit` (or :meth:`abort`) leaves every target as it was and
      no temporary file behind.
    * :meth:`commit` journals the set, then renames in staging order except the primary
      output (the first file given to :meth:`stage`: the bake's ``-o``), which is renamed
      last; see :mod:`psdbake.journal`. A rename that fails puts back the ones already done
      (from hard-linked backups); a process killed between two renames leaves each file
      whole, old or new, the primary new only if all are, and a journal from which the
      next commit to that output (or :func:`recover`) completes the set first. A ``.gltf``
      is never beside a ``.bin`` it does not describe (the .bin is named by its content).
    * Two staged files with one target are refused (``error``, exit 2) before anything is
      renamed. ``obsolete`` callbacks, called at commit under the lock, name files the
      commit replaces (the .bin the previous .gltf names): removed after the renames.
      ``after_commit`` callbacks run once all is done; their failures are ignored.
    """

    def __init__(self, error: type[InputError] = InputError) -> None:
        self.error = error
        self.staged: list[tuple[Path, Path]] = []  # (temporary file, target)
        self.primary: Path | None = None
        self.obsolete: list[Callable[[], Path | None]] = []
        self.after_commit: list[Callable[[], object]] = []
        self._fds: list[int] = []  # the staged files, open: their writer is alive

    def targets(self) -> list[Path]:
        """The files this transaction will write, in staging order."""
        return [target for _, target in self.staged]

    def _claim(self, path: Path, error: type[InputError]) -> None:
        if not path.parent.is_dir():
            raise error(
                f"cannot write: the output folder does not exist ({str(path.parent)!r})", path=path
            )
        if any(path_key(path) == path_key(t) for t in self.targets()):
            raise error("two outputs of one run are this same file", path=path)

    def _new_temp(
        self, folder: Path, name: str, data: Data, path: Path, error: type[InputError], digest=None
    ) -> Path:
        tmp: Path | None = None
        try:
            if not folder.is_dir():
                raise FileNotFoundError(2, "the output folder does not exist")
            tmp, fd = journal.create_temp(folder, name)
            self._fds.append(fd)
            _write_temp(fd, data, digest)
        except OSError as exc:
            if tmp is not None:
                tmp.unlink(missing_ok=True)
            raise error(f"cannot write: {exc.strerror or exc}", path=path) from None
        return tmp

    def stage(
        self, path: str | PathLike[str], data: Data, *, error: type[InputError] | None = None
    ) -> Path:
        """Write ``data`` for ``path`` to a temporary file beside it; returns ``path``."""
        path, error = Path(path), error or self.error
        self._claim(path, error)
        tmp = self._new_temp(path.parent, path.name, data, path, error)
        self.staged.append((tmp, path))
        if self.primary is None:
            self.primary = path
        return path

    def stage_named(
        self,
        folder: Path,
        data: Data,
        name: Callable[[str], str],
        *,
        error: type[InputError] | None = None,
    ) -> Path:
        """Stage ``data`` under the name ``name(sha256 hex digest of data)`` in ``folder``:
        a content-named file (hashed while it is written, so never held whole)."""
        error = error or self.error
        digest = hashlib.sha256()
        tmp = self._new_temp(folder, "named", data, folder, error, digest)
        path = folder / name(digest.hexdigest())
        try:
            self._claim(path, error)
        except InputError:
            tmp.unlink(missing_ok=True)
            raise
        self.staged.append((tmp, path))
        return path

    def _close(self) -> None:
        for fd in self._fds:
            os.close(fd)
        self._fds.clear()

    def abort(self) -> None:
        """Drop every staged file; the targets are untouched."""
        for tmp, _ in self.staged:
            tmp.unlink(missing_ok=True)
        self.staged.clear()
        self._close()

    def _order(self) -> list[tuple[Path, Path]]:
        """The renames: staging order, the primary output last."""
        key = None if self.primary is None else path_key(self.primary)
        last = [s for s in self.staged if path_key(s[1]) == key]
        return [s for s in self.staged if path_key(s[1]) != key] + last

    def commit(self) -> list[Path]:
        """Rename every staged file over its target (see the class docstring)."""
        targets = self.targets()
        if not targets:
            return []
        order = self._order()
        primary = order[-1][1]
        try:
            with journal.folder_lock(primary.parent):
                self._commit_locked(primary, order)
        finally:  # staged files not renamed (an error) go; renamed ones are not there
            for tmp, _ in self.staged:
                tmp.unlink(missing_ok=True)
            self.staged.clear()
            self._close()
        for callback in self.after_commit:
            try:
                callback()
            except OSError:
                pass
        return targets

    def _commit_locked(self, primary: Path, order: list[tuple[Path, Path]]) -> None:
        keys = {path_key(t) for t in self.targets()}
        journal.recover(primary, locked=True)  # a killed run's commit first: ours is newer
        gone = [p for p in (f() for f in self.obsolete) if p is not None]
        gone = [p for p in gone if path_key(p) not in keys]
        if len(order) == 1:  # one rename is atomic by itself
            self._rename_one(*order[0])
            for path in gone:
                path.unlink(missing_ok=True)
            return
        files = [(tmp, target, journal.backup_path(target)) for tmp, target in order]
        where = journal.journal_path(primary)
        data = journal.record(where, files, gone)
        try:
            journal.write(where, data)
        except OSError as exc:
            raise self.error(f"cannot write: {exc.strerror or exc}", path=where) from None
        for _, target, backup in files:
            try:
                os.link(target, backup)
            except OSError:  # no previous version (or no hard links here: no backup)
                pass
        try:
            for tmp, target, _ in files:
                journal.rename(tmp, target)
        except OSError as exc:  # put back the ones done (the journal says so first)
            back = {**data, "direction": "back"}
            for step in (journal.write, journal.complete):
                try:
                    step(where, back)
                except OSError:  # what is left, the next run's recovery completes
                    pass
            raise self.error(f"cannot write: {exc.strerror or exc}", path=target) from None
        try:
            journal.complete(where, data)  # the renames are done: syncs, removes, cleans up
        except OSError as exc:
            raise self.error(f"cannot write: {exc.strerror or exc}", path=where) from None

    def _rename_one(self, tmp: Path, target: Path) -> None:
        try:
            journal.rename(tmp, target)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise self.error(f"cannot write: {exc.strerror or exc}", path=target) from None
        journal.kill_point()
        journal.sync_folders([target])

    def __enter__(self) -> Transaction:
        return self

    def __exit__(self, kind: object, *_: object) -> None:
        if self.staged:  # not committed: an error, or an early return
            self.abort()


def recover(output: str | PathLike[str], others: Iterable[Path | None] = ()) -> list[Path] | None:
    """Before a run writes ``output``: complete the commit a killed run left for it (see
    :mod:`psdbake.journal`), then remove the temporary files of dead runs beside
    ``output`` and the ``others`` it will write. Returns the files the journal listed, or
    None when there was none. A journal that cannot be completed is an InputError (exit 2)."""
    output = Path(output)
    done = journal.recover(output)
    journal.clean_stale([output, *(Path(p) for p in others if p is not None)])
    return done


# ---------------------------------------------------------------- outputs vs inputs


def path_key(path: Path) -> str:
    """A path as a comparable key: absolute, normalized, case-folded where the OS is."""
    return os.path.normcase(os.path.abspath(path))


def _same(a: Path, b: Path) -> bool:
    """One file: the same absolute path, or (both existing) the same inode."""
    if path_key(a) == path_key(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_not_inputs(
    outputs: Mapping[str, Path | None],
    inputs: Mapping[str, Path],
    *,
    force: bool = False,
    allowed: Path | None = None,
) -> None:
    """No output is an input (InputError naming both, exit 2); with ``force``, ``-o`` may
    be the input glTF itself (``allowed``, or the one named IN)."""
    for option, out in outputs.items():
        if out is None:
            continue
        for name, source in inputs.items():
            if not _same(Path(out), Path(source)):
                continue
            own = allowed is not None and _same(Path(source), allowed) or name == "IN"
            if (
                force
                and own
                and option in ("-o", "the output's .glb file", "the output's .gltf file")
            ):
                continue
            if name == "IN" and option == "-o":
                raise InputError("output is the input file; pass --force to overwrite it", path=out)
            raise InputError(f"{option} would overwrite {name}", path=out)


def check_output_paths(paths: dict[str, Path | None]) -> None:
    """Every output can be written: its folder exists and is writable, it is not a folder
    itself, and no two outputs are the same file (InputError naming the option)."""
    seen: dict[str, str] = {}
    for option, path in paths.items():
        if path is None:
            continue
        path = Path(path)
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise InputError(
                f"{option}: folder {str(folder)!r} does not exist; create it first "
                f"(mkdir -p {folder})",
                path=path,
            )
        if path.is_dir():
            raise InputError(f"{option}: is a folder, give a file name", path=path)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise InputError(f"{option}: folder {str(folder)!r} is not writable", path=path)
        key = os.path.normcase(os.path.abspath(path))
        if key in seen:
            raise InputError(f"{option} and {seen[key]} are the same file", path=path)
        seen[key] = option


__all__ = [
    "Transaction",
    "atomic_write",
    "check_not_inputs",
    "check_output_paths",
    "path_key",
    "recover",
]
