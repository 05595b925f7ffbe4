"""Writing files and run folders safely, for perception, rl, evaluation and the envs alike.

:func:`atomic_write` is the one way mvfm writes a file a reader might see half-written: a temporary file in the
same folder (so the final step is a rename, never a copy across filesystems), flushed and fsynced, moved into
place with ``os.replace``, and removed if anything fails. :func:`claim_run_dir` gives every run its own folder,
:func:`folder_name` keeps a name given for one (a run, a sweep) inside its parent, :func:`refuse_existing_run`
keeps a new run out of an earlier one's folder, and :class:`RunDirLock` keeps a folder to one process at a time.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb", *, fsync: bool = True, newline: str | None = None,
                 prefix: str | None = None) -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; on success it replaces ``path`` atomically.

    The temporary file keeps ``path``'s suffix (``np.save`` and ``savefig`` read it), gets the permissions a
    plain ``open`` would give (``mkstemp``'s 0600 would hide it from other users) and is deleted when the
    ``with`` block raises. Parent folders are created. ``prefix`` names the temporary file (default
    ``.<name>.``, which :func:`remove_temporaries` finds), for stores that sweep up the leftovers of killed writers
    by name.

    Raises:
        OSError: with ``errno.ENOSPC`` (or ``EDQUOT``) and a message naming ``path``, what was written and what is
            free, when the disk fills, whoever wrote (torch reports it as a RuntimeError whose context is the
            OSError); ``path`` keeps its earlier content.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    target = Path(path)
    if target.is_dir():
        raise _named(IsADirectoryError(errno.EISDIR, "Is a directory"), target,
                     "it is a folder: give the path of a file to write")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=prefix or f".{target.name}.", suffix=f".tmp{target.suffix}",
                                   dir=target.parent)
    except OSError as exc:  # its message would name the hidden temporary file, not the file being written
        raise _named(exc, target, f"its folder {target.parent} cannot be written to; write it elsewhere, or fix "
                                  "the folder's permissions") from None
    try:
        with contextlib.suppress(OSError, AttributeError):
            os.fchmod(fd, 0o666 & ~_umask())
        f: IO[Any] = os.fdopen(fd, "w", encoding="utf-8", newline=newline) if mode == "w" else os.fdopen(fd, "wb")
        with f:
            yield f
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        written = 0
        with contextlib.suppress(OSError):
            written = os.path.getsize(tmp)
            os.unlink(tmp)
        full = _disk_full(exc)
        if full is None:
            raise
        raise _disk_full_error(target, full, written) from exc


def check_output_file(path: str | os.PathLike, option: str, *, example: str) -> None:
    """Raise one line naming ``option`` before the work whose result goes to ``path``, where that file cannot be
    written: ``path`` is a folder (the line suggests ``<path>/<example>``), or the folder it goes in is a file or
    cannot be written to."""
    target = Path(path)
    if target.is_dir():
        raise IsADirectoryError(f"{option} {target} is a folder: give the path of a file, e.g. {target / example}")
    folder = target.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent  # the folder that exists and would hold the ones atomic_write creates
    if not folder.is_dir():
        raise NotADirectoryError(f"{option} {target}: {folder} is a file, not a folder; write the file elsewhere")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(f"{option} {target}: the folder {folder} cannot be written to; write the file "
                              "elsewhere, or fix the folder's permissions")


def _named(exc: OSError, target: Path, problem: str) -> OSError:
    """``exc`` (its type and errno kept) with one line naming ``target`` instead of a temporary file."""
    if _disk_full(exc) is not None:
        return _disk_full_error(target, exc, 0)
    reason = exc.strerror or type(exc).__name__
    named = type(exc)(f"cannot write {target} ({reason}): {problem}")
    named.errno = exc.errno
    return named


def _disk_full(exc: BaseException) -> OSError | None:
    """The ENOSPC/EDQUOT error in ``exc`` or in what it was raised from or during, or None."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        if isinstance(current, OSError) and current.errno in (errno.ENOSPC, errno.EDQUOT):
            return current
        current = current.__cause__ or current.__context__
    return None


def _disk_full_error(target: Path, cause: OSError, written: int) -> OSError:
    free = None
    with contextlib.suppress(OSError):
        free = shutil.disk_usage(target.parent).free
    quota = " (a disk quota)" if cause.errno == errno.EDQUOT else ""
    error = OSError(
        f"no space left on the device of {target.parent}{quota} to write {target}: the disk filled after "
        f"{written / 1e6:.1f} MB of it, and {'?' if free is None else f'{free / 1e6:.1f}'} MB are free with the partial "
        f"file removed; {target.name} keeps what it held before (if it existed). Free space there, or write to "
        f"another disk")
    error.errno = cause.errno
    return error


def remove_temporaries(folder: str | os.PathLike, suffix: str = "*") -> list[Path]:
    """Delete the temporary files :func:`atomic_write` leaves in ``folder`` when its process is killed (``kill -9``,
    the OOM killer) mid-write (``.<name>.<random>.tmp<suffix>`` with the default prefix; ``suffix`` a glob, e.g.
    ``.ckpt``); returns them. Only for a folder no other process writes (a run folder under its
    :class:`RunDirLock`)."""
    folder = Path(folder)
    removed = []
    for tmp in folder.glob(f".*.tmp{suffix}") if folder.is_dir() else []:
        with contextlib.suppress(OSError):
            tmp.unlink()
            removed.append(tmp)
    return removed


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_write(path, "w") as f:
        f.write(text)
    return Path(path)


def atomic_write_json(path: str | os.PathLike, data: Any, *, prefix: str | None = None, **dump: Any) -> Path:
    """Write ``data`` as JSON (``json.dump`` keywords in ``dump``) to ``path`` atomically, newline-terminated;
    ``prefix`` names the temporary file as in :func:`atomic_write`."""
    with atomic_write(path, "w", prefix=prefix) as f:
        json.dump(data, f, **dump)
        f.write("\n")
    return Path(path)


def atomic_save(path: str | os.PathLike, save: Callable[[IO[bytes]], Any]) -> Path:
    """``save(fileobj)`` (``torch.save``, ``np.save``, ``fig.savefig`` ...) into ``path`` atomically."""
    with atomic_write(path, "wb") as f:
        save(f)
    return Path(path)


def claim_run_dir(parent: str | os.PathLike, name: str) -> Path:
    """Create and return ``parent/name``, or ``name-2``, ``name-3``, ... if taken: runs started in the same second
    (their names are timestamps) get folders of their own instead of writing into one another's logs."""
    parent = Path(parent)
    parent.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        run_dir = parent / (name if k == 1 else f"{name}-{k}")
        try:
            run_dir.mkdir()  # atomic: exactly one process creates a folder
            return run_dir
        except FileExistsError:
            continue
    raise RuntimeError(f"no free run folder name for {parent / name} after 10000 tries")


def beside(listing: str | os.PathLike, path: str | os.PathLike) -> str:
    """``path`` as a file that lists other files (``latest.json``) stores it: relative to the listing's own folder,
    so that the listing and what it names can be moved or read from any folder together."""
    return os.path.relpath(os.path.abspath(path), os.path.dirname(os.path.abspath(listing)))


def listed(listing: str | os.PathLike, stored: str) -> Path:
    """A path that ``listing`` stores (:func:`beside`), as a path from here: absolute as it is, else against the
    listing's folder; a listing written before paths were stored that way named them from the folder the writer
    ran in, and such a path is still taken from here when it exists here and not beside the listing."""
    path = Path(stored)
    if path.is_absolute():
        return path
    from_listing = Path(os.path.dirname(os.path.abspath(listing))) / path
    return path if path.exists() and not from_listing.exists() else from_listing


def folder_name(name: str, what: str, elsewhere: str) -> str:
    """``name`` if it names one folder inside its parent, else a ValueError: a name given for a run or a sweep is one
    path component, so the run stays in its parent folder (``../x``, an absolute path or ``${oc.env:HOME}`` would
    write elsewhere). ``what`` is the option (``trainer.run_name``, ``--name``); ``elsewhere`` says how to put the
    folder in another parent (``set trainer.run_dir=PATH``)."""
    if not name:
        problem = "it is empty"
    elif name in (".", ".."):
        problem = "it names the parent folder itself" if name == "." else "it names the folder above the parent"
    elif os.path.isabs(name):
        problem = "it is an absolute path"
    elif "/" in name or (os.sep != "/" and os.sep in name) or (os.altsep and os.altsep in name):
        problem = "it is a path, with '/'"
    elif "\0" in name:
        problem = "it holds a NUL character"
    else:
        return name
    raise ValueError(f"{what} {name!r} is not a folder name ({problem}): it names a folder, so it must be one path "
                     f"component, without '/' and other than '.', '..' or empty; to put the folder elsewhere, "
                     f"{elsewhere}")


def refuse_existing_run(run_dir: str | os.PathLike, what: str, resume: str) -> None:
    """Raise FileExistsError when ``run_dir`` holds checkpoints of an earlier run: a new run started there would
    write over them and mix its logs with the earlier run's. ``what`` is the option that named the folder
    (``trainer.run_name``, ``--run-name``); ``resume`` the command that continues the earlier run."""
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / "checkpoints"
    stored = sorted(p.name for p in ckpt_dir.glob("*.ckpt") if not p.name.startswith(".")) if ckpt_dir.is_dir() else []
    if stored:
        sep = "=" if "." in what else " "
        raise FileExistsError(
            f"{what}{sep}{run_dir.name}: {run_dir} holds an earlier run ({len(stored)} checkpoint"
            f"{'s' if len(stored) > 1 else ''} in checkpoints/, e.g. {stored[-1]}); continue it with `{resume}`, or "
            f"start a new run under a fresh name, e.g. {what}{sep}{fresh_name(run_dir)}")


def fresh_name(run_dir: str | os.PathLike) -> str:
    """``<name>-2``, ``<name>-3`` ...: the first of them that no folder beside ``run_dir`` has."""
    run_dir = Path(run_dir)
    k = 2
    while (run_dir.parent / f"{run_dir.name}-{k}").exists():
        k += 1
    return f"{run_dir.name}-{k}"


class RunDirInUse(RuntimeError):
    """A run folder another process holds (:class:`RunDirLock`)."""


class RunDirLock:
    """An exclusive OS lock on ``<run_dir>/.lock`` (``fcntl.flock``; the ``filelock`` package where there is no
    fcntl), held by the one process that writes into a run folder for as long as it runs, so a second run of that
    folder (a second ``rl fit`` or ``pretrain`` with the same name, a ``--resume`` of a running run, a second sweep)
    fails at once instead of interleaving its checkpoints and logs. The operating system drops the lock when the
    process ends, however it ends (a kill -9 included); the holder writes its pid, host and command into the file, so
    the error names them. The file stays: deleting it could let two processes lock two different files."""

    FILE = ".lock"

    def __init__(self, run_dir: str | os.PathLike, what: str = "run folder") -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / self.FILE
        self.what = what
        self._fd: int | None = None
        self._filelock: Any = None

    def acquire(self) -> RunDirLock:
        """Take the lock (creating the folder), or raise :class:`RunDirInUse` naming the holder."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl
        except ImportError:  # no POSIX locks: filelock's own (no holder recorded)
            from filelock import FileLock, Timeout

            self._filelock = FileLock(str(self.path), timeout=0)
            try:
                self._filelock.acquire()
            except Timeout:
                raise self._in_use("") from None
            return self
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = self._holder(fd)
            os.close(fd)
            raise self._in_use(holder) from None
        # the line (the form _HOLDER_LINE reads) is written over the old one and then cut to its length, so the file
        # is never empty once written
        line = f"process {os.getpid()} on {socket.gethostname()}: {' '.join(sys.argv)}\n".encode()
        os.pwrite(fd, line, 0)
        os.ftruncate(fd, len(line))
        self._fd = fd
        return self

    HOLDER_WAIT_S = 2.0
    """How long a refused process waits for the holder's line: the holder takes the lock before it writes it."""

    def _holder(self, fd: int) -> str:
        """The holder's line. Read again, for up to :attr:`HOLDER_WAIT_S`, while the file is empty (a first holder
        that has not written its line yet) or names a process of this host that has ended (the previous holder's
        line, not yet overwritten)."""
        deadline = time.monotonic() + self.HOLDER_WAIT_S
        while True:
            text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
            if (text and _names_a_live_process(text)) or time.monotonic() >= deadline:
                return text
            time.sleep(0.01)

    def check_free(self) -> None:
        """Raise :class:`RunDirInUse` if another process holds the folder (nothing is created)."""
        if self.path.is_file():
            self.acquire().release()

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the lock
            self._fd = None
        if self._filelock is not None:
            self._filelock.release()
            self._filelock = None

    def __enter__(self) -> RunDirLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()

    def _in_use(self, holder: str) -> RunDirInUse:
        by = f"another process ({holder})" if holder else "another process"
        return RunDirInUse(f"{self.what} {self.run_dir} is in use by {by}: one process writes a run folder at a "
                           f"time; wait for that one to end (or stop it), or start this run under another name")


_HOLDER_LINE = re.compile(r"process (\d+) on (\S+): ")
"""The start of the line a :class:`RunDirLock` holder writes: its pid and host."""


def _names_a_live_process(line: str) -> bool:
    """Whether a lock file's holder line names a running process (True where that cannot be told: another host, or
    no such line)."""
    match = _HOLDER_LINE.match(line)
    if match is None or match.group(2) != socket.gethostname():
        return True
    try:
        os.kill(int(match.group(1)), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it runs, as another user
        return True
    return True


__all__ = ["RunDirInUse", "RunDirLock", "atomic_save", "atomic_write", "atomic_write_json", "atomic_write_text",
           "beside", "check_output_file", "claim_run_dir", "folder_name", "fresh_name", "listed", "refuse_existing_run",
           "remove_temporaries"]
