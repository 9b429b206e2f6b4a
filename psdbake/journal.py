"""The commit journal behind :class:`~psdbake.files.Transaction`: several files renamed as
one set, completed by the next run when a process is killed between two renames.

POSIX renames one file atomically, never several. So a transaction of more than one file
commits like a redo log, all of it under an exclusive ``flock`` of the primary output's
folder (:func:`folder_lock`; the primary is the bake's ``-o``):

1. every staged file is complete and fsynced (the bake and every check are done);
2. the journal ``.<primary name>.psdbake-journal`` is written to a temporary file, fsynced
   and renamed in (it exists whole or not at all), then the folder is fsynced: from here
   on the transaction is decided;
3. each target's previous version is hard-linked aside (``.<name>.<hex>.psdbake-old``);
4. the staged files are renamed over their targets, the primary output last, so a new
   primary means a new set;
5. the folders are fsynced, the replaced files the transaction made obsolete (a .gltf's
   previous content-named .bin) removed, the backups removed, the journal removed.

:func:`recover` (under the same lock) finds a journal only when its writer died between
2 and 5. It **rolls forward**: a staged file still there is renamed over its target (it was
complete before the journal was written, and it is the result the killed run was asked
for); one already gone was renamed (its target has its inode). Only if a staged file is
gone and its target is not it (someone removed the temporary file) is the set rolled back
from the backups instead, and the journal first rewritten to say so, so that recovery
killed half-way continues the same way. A target whose inode is neither its previous
version's nor the staged file's was written since the kill by someone else: it is left as
it is, newer than either set. Every step is a rename whose source is gone once done, or an
unlink: recovery is idempotent. Paths are stored relative to the journal's folder with
symlinked folders resolved, so `-o link/out.glb --report ../r.json` names the right file.

Temporary files (:func:`create_temp`) are ``flock``-ed by their writer for as long as it
lives, and created under a shared lock of their folder: a cleaner holding the folder
exclusively (:func:`clean_stale`) can take the lock of a temporary file only if its writer
is dead, and removes only those.

Two test hooks (the tests' only way in): ``PSDBAKE_TEST_KILL_AFTER_RENAME=N`` makes the
process SIGKILL itself right after its N-th rename of a transaction or a recovery (0: just
before the first); ``PSDBAKE_TEST_KILL_AFTER_SECONDS=S`` has it SIGKILLed S seconds after
it creates its first temporary file (by a forked watchdog: at that moment, whatever the
process is doing, a system call included).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import stat
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

from psdbake.errors import InputError

try:
    import fcntl
except ImportError:  # no flock (Windows): no locks, and no temporary file is ever stale
    fcntl = None  # type: ignore[assignment]

JOURNAL = ".psdbake-journal"
KILL_ENV = "PSDBAKE_TEST_KILL_AFTER_RENAME"
KILL_TIMER_ENV = "PSDBAKE_TEST_KILL_AFTER_SECONDS"
_TEMP = re.compile(r"\.[0-9a-f]{12}\.tmp")  # the tail of every temporary name
_STAGED = re.compile(r"\.[^/\\]+\.[0-9a-f]{12}\.tmp")
_BACKUP = re.compile(r"[0-9a-f]{12}\.psdbake-old")  # after ".<target name>."
_renames = [0]  # renames made by this process (the test hook counts them)


def journal_path(primary: Path) -> Path:
    return primary.parent / f".{primary.name}{JOURNAL}"


def backup_path(target: Path) -> Path:
    return target.parent / f".{target.name}.{secrets.token_hex(6)}.psdbake-old"


@contextmanager
def folder_lock(folder: Path, exclusive: bool = True) -> Iterator[None]:
    """``flock`` on ``folder`` while the block runs (released when its descriptor closes,
    so also when the process dies). Where a folder cannot be locked, no lock."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        yield
        return
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            except OSError:
                pass
        yield
    finally:
        os.close(fd)


def create_temp(folder: Path, name: str, *, locked: bool = False) -> tuple[Path, int]:
    """A new ``.NAME.<12 hex>.tmp`` in ``folder`` (mode 0666 less the umask), open for
    writing and ``flock``-ed by this process until the descriptor is closed. ``locked``: the
    caller already holds the folder's lock (exclusively)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    if KILL_TIMER_ENV in os.environ:
        _arm_watchdog(float(os.environ.pop(KILL_TIMER_ENV)))
    with nullcontext() if locked else folder_lock(folder, exclusive=False):
        tmp = folder / f".{name}.{secrets.token_hex(6)}.tmp"
        fd = os.open(tmp, flags, 0o666)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                pass
    return tmp, fd


def _arm_watchdog(seconds: float) -> None:
    """The timed test hook (module docstring): a forked child SIGKILLs this process."""
    parent = os.getpid()
    if os.fork() == 0:
        time.sleep(seconds)
        if os.getppid() == parent:
            os.kill(parent, signal.SIGKILL)
        os._exit(0)


def _stale(path: Path) -> bool:
    """Whether ``path``'s writer is dead: its ``flock`` can be taken."""
    if fcntl is None:
        return False
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):  # psdbake writes regular files only
            return False
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)


def clean_stale(paths: list[Path], names: tuple[str, ...] = ("named",)) -> None:
    """Remove the temporary files of dead writers for the targets ``paths`` (and the
    content-named ``names`` staged in their folders), one folder at a time."""
    by_folder: dict[Path, set[str]] = {}
    for path in paths:
        by_folder.setdefault(path.parent, set(names)).add(path.name)
    for folder, stems in by_folder.items():
        with folder_lock(folder):
            try:
                entries = os.listdir(folder)
            except OSError:
                continue
            for entry in entries:
                tail = _TEMP.search(entry)
                if tail is None or tail.end() != len(entry) or not entry.startswith("."):
                    continue
                stem = entry[1 : tail.start()].removesuffix(JOURNAL)
                if stem in stems and _stale(folder / entry):
                    try:  # a folder of that name, or a dead user's file in a sticky /tmp
                        (folder / entry).unlink()
                    except OSError:
                        pass


def kill_point() -> None:
    """The test hook (module docstring): SIGKILL here once N renames are done."""
    wanted = os.environ.get(KILL_ENV, "")
    if wanted.isdigit() and _renames[0] == int(wanted):
        os.kill(os.getpid(), signal.SIGKILL)


def rename(src: Path, dst: Path) -> None:
    kill_point()
    os.replace(src, dst)
    _renames[0] += 1


def sync_folders(paths: list[Path]) -> None:
    """fsync the folders of ``paths`` (the renames themselves durable), where possible."""
    for folder in dict.fromkeys(p.parent for p in paths):
        try:
            fd = os.open(folder, os.O_RDONLY)
        except OSError:
            continue
        try:
            os.fsync(fd)
        except OSError:
            pass
        finally:
            os.close(fd)


def inode(path: Path) -> list[int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [st.st_dev, st.st_ino]


# ------------------------------------------------------------------------- the journal
def write(journal: Path, record: dict) -> None:
    """``record`` as the journal, whole or not at all (the folder's lock is held)."""
    tmp, fd = create_temp(journal.parent, journal.name[1:], locked=True)  # .NAME.psdbake-journal.…
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(json.dumps(record, indent=1).encode())
            fh.flush()
            os.fsync(fh.fileno())
        rename(tmp, journal)
    finally:
        tmp.unlink(missing_ok=True)
    sync_folders([journal])


def record(journal: Path, files: list[tuple[Path, Path, Path]], obsolete: list[Path]) -> dict:
    """The journal of renaming ``files`` (staged, target, backup) in that order, then
    removing ``obsolete``: paths relative to the journal's folder (both real: symlinked
    folders resolved), inodes to tell a staged file renamed from one lost and a target
    changed since."""
    base = os.path.realpath(journal.parent)

    def rel(path: Path) -> str:
        # from the folders' real paths: `-o link/out.glb --report ../r.json` with `link` a
        # symlinked folder names a file that `link/../r.json` as text does not
        real = os.path.join(os.path.realpath(path.parent), path.name)
        try:
            return os.path.relpath(real, base)
        except ValueError:  # another drive (Windows): no relative path
            return real

    entries = [
        {
            "staged": rel(staged),
            "target": rel(target),
            "inode": inode(staged),
            "backup": rel(backup),
            "previous": inode(target),
        }
        for staged, target, backup in files
    ]
    return {
        "psdbake_journal": 1,
        "direction": "forward",
        "files": entries,
        "obsolete": [rel(p) for p in obsolete],
    }


def _check(data: dict) -> None:
    """ValueError unless ``data`` is a journal psdbake writes: a temporary file and a
    backup beside each target, with psdbake's names, and the files to remove in the
    journal's own folder (a journal planted in a folder can do no more than its planter).
    Explicit checks, not asserts: ``python -O`` keeps them."""
    ok = data["psdbake_journal"] == 1 and data["direction"] in ("forward", "back")
    names = [e[k] for e in data["files"] for k in ("staged", "target", "backup")]
    ok = ok and all(isinstance(n, str) and "\x00" not in n for n in names + data["obsolete"])
    for entry in data["files"]:
        staged, target, backup = (Path(entry[k]) for k in ("staged", "target", "backup"))
        ok = ok and staged.parent == target.parent == backup.parent
        ok = ok and _STAGED.fullmatch(staged.name) is not None
        ok = ok and backup.name.startswith(f".{target.name}.")
        ok = ok and _BACKUP.fullmatch(backup.name[len(target.name) + 2 :]) is not None
        for key in ("inode", "previous"):
            ok = ok and (entry[key] is None or [type(v) for v in entry[key]] == [int, int])
    if not (ok and all(Path(p).parent == Path(".") for p in data["obsolete"])):
        raise ValueError("not a journal psdbake writes")


def _read(journal: Path) -> dict:
    try:
        data = json.loads(journal.read_bytes())
        _check(data)
    except (OSError, ValueError, KeyError, TypeError):
        raise InputError(
            "cannot recover: not a psdbake commit journal (remove it by hand)", path=journal
        ) from None
    return data


def _real_folder(journal: Path) -> Path:
    return Path(os.path.realpath(journal.parent))


def _paths(journal: Path, entry: dict) -> tuple[Path, Path, Path]:
    base = _real_folder(journal)  # as :func:`record` wrote them
    staged, target, backup = (base / entry[k] for k in ("staged", "target", "backup"))
    return staged, target, backup


def complete(journal: Path, data: dict) -> str:
    """Carry out the journal ``data`` (see the module docstring); returns the direction."""
    entries = [(_paths(journal, e), e) for e in data["files"]]
    forward = data["direction"] == "forward" and all(
        staged.exists() or inode(target) == e["inode"] for (staged, target, _), e in entries
    )
    if not forward and data["direction"] == "forward":
        write(journal, {**data, "direction": "back"})  # decided: a killed recovery goes on
    for (staged, target, backup), e in entries if forward else reversed(entries):
        if inode(target) not in (e["previous"], e["inode"]):
            continue  # changed since the kill (another run wrote it): newer than either set
        if forward and staged.exists():
            rename(staged, target)
        elif not forward and backup.exists():
            rename(backup, target)
        elif not forward and e["previous"] is None and inode(target) == e["inode"]:
            if target.parent == _real_folder(journal):  # no previous version (elsewhere,
                target.unlink(missing_ok=True)  # a planted inode could name any file)
    kill_point()
    sync_folders([target for (_, target, _), _ in entries])
    if forward:
        for path in data["obsolete"]:
            (journal.parent / path).unlink(missing_ok=True)
    for (staged, _, backup), _ in entries:
        staged.unlink(missing_ok=True)
        backup.unlink(missing_ok=True)
    journal.unlink(missing_ok=True)
    sync_folders([journal])
    return "forward" if forward else "back"


def recover(primary: Path, *, locked: bool = False) -> list[Path] | None:
    """Complete the commit a killed run left for the output ``primary``, if any (under its
    folder's lock unless ``locked``); returns the files it listed, or None. An OSError (a
    read-only folder) is an InputError naming the journal: exit 2."""
    journal = journal_path(primary)
    if not os.path.lexists(journal):
        return None
    with nullcontext() if locked else folder_lock(primary.parent):
        if not os.path.lexists(journal):  # completed meanwhile by a concurrent run
            return None
        data = _read(journal)
        try:
            complete(journal, data)
        except OSError as exc:
            raise InputError(
                f"cannot complete the commit a killed run left: {exc.strerror or exc}",
                path=journal,
            ) from None
    return [_paths(journal, e)[1] for e in data["files"]]
