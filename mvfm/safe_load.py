"""Loading checkpoints without running code from them.

``torch.load(weights_only=False)`` unpickles arbitrary Python objects, and unpickling can call any function
a file names: a shared ``.ckpt`` could run commands on the machine that opens it. Every checkpoint mvfm
reads (``rl eval --checkpoint``/``--sweep``, ``rl fit --resume``, ``pretrain --resume``, head and backbone
files) goes through :func:`load_checkpoint`, which only rebuilds tensors and plain values
(``torch.load(weights_only=True)``). Before torch reads anything, it reads the globals (functions and classes) the
file's pickle data names (:func:`globals_holding_code`): a file naming one beyond torch's ``weights_only`` allow-list
holds code and is refused as such, whatever torch would have said about it. It then checks every entry of the zip
archive against the CRC-32 that ``torch.save`` stored with it (torch.load does not: a bit-flipped tensor would
load), and turns every failure into one :class:`CheckpointLoadError` line that names the file. Lightning's own resume load goes through it too (``AtomicCheckpointIO.load_checkpoint``).

This module imports torch only when called, so ``mvfm --help`` stays fast.
"""

from __future__ import annotations

import _compat_pickle
import io
import mmap
import os
import pickle
import pickletools
import re
import struct
import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

SAFE_GLOBALS: tuple[Callable[..., Any] | type, ...] = ()
"""Python objects, beyond torch's default ``weights_only`` allow-list (tensors, dtypes, ``torch.Size``, dict,
OrderedDict, list, tuple, set, str, bytes, int, float, bool, None), that the checkpoints mvfm writes need.

Empty on purpose: every value in ``rl fit`` checkpoints (``mvfm`` entry: ``dataclasses.asdict`` of the
config, ``EnvInfo.to_dict()``, head hparams, episodes cast to bool/int/float) and ``pretrain`` checkpoints
(``hyper_parameters`` from the ``OmegaConf.to_object`` recipe) is plain, and so is what Lightning 2.6 adds
(loops, optimizer and LambdaLR states, the ModelCheckpoint and Timer callback states: str paths, floats,
tensors). Checked with ``torch.serialization.get_unsafe_globals_in_checkpoint`` on checkpoints of tiny runs
(rl fit on the toy env and on ProcRoom, with and without ``trainer.max_time``; pretrain with its LR schedule);
the tests that train and then reload (tests/rl/test_fit.py, tests/evaluation/test_eval_checkpoint.py,
tests/perception_train/test_pretrain.py) keep checking it. When a new writer needs a type, store a plain
value instead; add an entry here only for an object Lightning itself stores, and say why next to it: every
entry is code a crafted file may call.
"""


class CheckpointLoadError(ValueError):
    """A checkpoint file mvfm refused or could not read (a ``ValueError``: the CLI prints it as one line)."""

    def __init__(self, path: str | os.PathLike, message: str, unsafe: bool = False) -> None:
        super().__init__(message)
        self.path = str(path)
        self.unsafe = unsafe
        """True when the file holds code: its pickle data names a function or class beyond tensors and plain values
        (possibly a crafted file). Such a file is never skipped for an older one."""


def load_checkpoint(path: str | os.PathLike, map_location: Any = "cpu", mmap: bool = False,
                    what: str = "checkpoint") -> Any:
    """``torch.load(path, weights_only=True)`` with mvfm's allow-list (:data:`SAFE_GLOBALS`).

    Args:
        path: the file to read.
        map_location: as for ``torch.load``.
        mmap: map the tensors instead of reading them (only zip checkpoints support it; ignored for others).
        what: what the file should be, for the messages ("head checkpoint", "rl fit checkpoint").

    Raises:
        FileNotFoundError: ``path`` is not a file.
        CheckpointLoadError: the file holds code (its pickle data names a function or class beyond tensors and
            plain values; ``unsafe`` is set, nothing in it ran), or it is truncated, corrupted or not a torch
            checkpoint.
    """
    import torch

    file = Path(path)
    if not file.is_file():
        kind = "is a folder, not a file" if file.is_dir() else "does not exist"
        raise FileNotFoundError(f"{what} {file} {kind}")
    allowed: list[Callable[..., Any] | tuple[Callable[..., Any], str]] = list(SAFE_GLOBALS)  # torch's parameter type
    is_zip = zipfile.is_zipfile(file)
    code = globals_holding_code(file)
    if code:
        raise holds_code_error(file, what, code)
    damaged = _crc_failure(file) if is_zip else None
    if damaged is not None:
        raise CheckpointLoadError(
            file,
            f"{file} is corrupted: its entry {damaged} fails the CRC-32 check that torch.save stored with it (bytes "
            f"changed on disk or in a copy). Copy it again, or use another checkpoint (a run keeps earlier ones in "
            f"<run>/checkpoints)",
        )
    try:
        if allowed:
            with torch.serialization.safe_globals(allowed):
                return torch.load(file, map_location=map_location, weights_only=True, mmap=mmap and is_zip)
        return torch.load(file, map_location=map_location, weights_only=True, mmap=mmap and is_zip)
    except pickle.UnpicklingError as exc:
        # the globals were read above: any refusal left is pickle data torch.save does not write (cut short,
        # bit-flipped or hand-made)
        raise _not_a_checkpoint(file, what, f"its pickle data is not what torch.save writes "
                                            f"({_weights_only_reason(str(exc))})") from exc
    except EOFError as exc:
        raise _not_a_checkpoint(file, what, "the file is empty" if file.stat().st_size == 0
                                else "it ends in the middle of its data") from exc
    except Exception as exc:  # torch reports a cut or bit-flipped zip as RuntimeError, OSError, ValueError ...
        if not is_zip and _starts_like_zip(file):
            # torch's own words for this vary with the size (OSError "Invalid argument", "failed finding central
            # directory"); Python's zipfile tells it plainly: the archive's index, stored at its end, is missing
            reason = "the zip archive torch.save writes ends early (its central directory, at the end, is missing)"
        elif not is_zip and isinstance(exc, (KeyError, IndexError, AttributeError, TypeError)):
            # torch's legacy reader trips over arbitrary bytes with a bare KeyError(101) and the like
            reason = "its bytes are neither the zip archive torch.save writes nor its older pickle format"
        else:
            reason = _first_sentence(str(exc)) or type(exc).__name__
        raise _not_a_checkpoint(file, what, reason) from exc


def globals_holding_code(path: str | os.PathLike) -> list[str]:
    """The globals (``module.name``) that the pickle data of a checkpoint names beyond what
    ``torch.load(weights_only=True)`` admits (torch's default allow-list, its user allow-list and
    :data:`SAFE_GLOBALS`; a module torch blocks, such as ``os`` or ``posix``, is never admitted), in the order they
    appear; empty for a file of tensors and plain values, and for a file whose pickle data cannot be read at all.

    Unpickling calls or builds every global a pickle names, so a file that names one of these holds code, whatever
    torch's reader would say about the file. The pickle data is read as it is stored, CRC-32 or not: every pickle
    of a zip archive (``<archive>/data.pkl`` for ``torch.save``), else the pickles at the start of the file (torch's
    legacy format: magic number, protocol, system info, the object, its storage keys; or a plain pickle). Each is
    walked with :func:`pickletools.genops`, nothing unpickled: ``GLOBAL`` and ``INST`` name a global, ``STACK_GLOBAL``
    takes its two names from the strings on the stack (pushed, memoized or duplicated before), and one whose names
    are not such strings, or an extension code (``EXT1/2/4``), counts as a global that cannot be checked. A walk
    that stops early (a file cut short) keeps what it found up to there."""
    import torch
    from torch import _weights_only_unpickler as unpickler

    with torch.serialization.safe_globals(list(SAFE_GLOBALS)):
        allowed = set(unpickler._get_allowed_globals()) | set(unpickler._get_user_allowed_globals())
    blocked = set(getattr(unpickler, "_blocklisted_modules", ("sys", "os", "posix", "nt")))
    found: dict[str, None] = {}
    for stream in _pickle_streams(Path(path)):
        named: list[tuple[str, str]] = []
        complete = _named_globals(stream, named)
        for module, name in named:
            # protocol 2 (torch.save's) stores Python 2 names, which unpickling maps back (torch's own map is a
            # subset of this one): subprocess.call is stored as commands.call
            if (module, name) in _compat_pickle.NAME_MAPPING:
                module, name = _compat_pickle.NAME_MAPPING[(module, name)]
            elif module in _compat_pickle.IMPORT_MAPPING:
                module = _compat_pickle.IMPORT_MAPPING[module]
            full = f"{module}.{name}" if name else module
            if module in blocked or full not in allowed:
                found[full] = None
        if not complete:
            break  # what follows a pickle that stops early is not a pickle (it may be tensor bytes)
    return list(found)


def holds_code_error(path: str | os.PathLike, what: str, code: list[str]) -> CheckpointLoadError:
    """The one line for a file that holds code (:func:`globals_holding_code` found ``code``)."""
    names = ", ".join(code[:3]) + (f" and {len(code) - 3} more" if len(code) > 3 else "")
    return CheckpointLoadError(
        path,
        f"{what} {path} holds code: its pickle data names {names}, which unpickling would call (tensors and plain "
        f"values need none of it); mvfm did not unpickle the file and nothing in it ran. It may be a crafted file: "
        f"keep it aside to inspect it, and only load checkpoints you trust; if you wrote it, store plain values "
        f"(dict, list, str, int, float, bool, tensors) instead",
        unsafe=True,
    )


_UNCHECKABLE = ("<a global named by values computed while unpickling>", "")
_STRING_OPS = frozenset({"STRING", "BINSTRING", "SHORT_BINSTRING", "UNICODE", "BINUNICODE", "SHORT_BINUNICODE",
                         "BINUNICODE8"})
_LEGACY_PICKLES = 5
"""Pickles torch's legacy format starts with (magic number, protocol, system info, the object, its storage keys)."""


def _pickle_streams(file: Path) -> Iterator[IO[bytes]]:
    """Each pickle a checkpoint holds, as a stream positioned at its start (see :func:`globals_holding_code`); the
    caller reads each to its end before taking the next."""
    if zipfile.is_zipfile(file):
        try:
            with zipfile.ZipFile(file) as archive:
                pickles = [_stored_bytes(file, archive, info) for info in archive.infolist()
                           if info.filename.endswith(".pkl")]
        except (zipfile.BadZipFile, OSError, EOFError, ValueError, struct.error):
            return  # an index torch.load cannot read either: it reports it
        for data in pickles:
            yield io.BytesIO(data)
        return
    if _starts_like_zip(file):  # a zip cut short, its index (at the end) gone: its entries, header by header
        with open(file, "rb") as f:
            for start in _pickle_offsets_before_the_cut(file):
                f.seek(start)
                yield f
        return
    with open(file, "rb") as f:
        for _ in range(_LEGACY_PICKLES):
            yield f  # the next pickle starts where this one ends


def _pickle_offsets_before_the_cut(file: Path) -> list[int]:
    """Where the data of each stored ``.pkl`` entry starts in a zip archive whose central directory (at its end) is
    gone, found by the entries' local headers. ``torch.save`` writes an entry's sizes after its data (flag bit 3, a
    data descriptor), so the pickle walk reads from there to its STOP, or to where the file was cut. A header
    signature that happens to occur inside tensor bytes only counts if it names a stored ``.pkl`` entry."""
    offsets = []
    with open(file, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
        offset = data.find(_LOCAL_HEADER)
        while offset != -1 and offset + 30 <= len(data):
            method, = struct.unpack("<H", data[offset + 8:offset + 10])
            name_length, extra_length = struct.unpack("<HH", data[offset + 26:offset + 30])
            name = data[offset + 30:offset + 30 + name_length]
            start = offset + 30 + name_length + extra_length
            if method == zipfile.ZIP_STORED and name.endswith(b".pkl") and start < len(data):
                offsets.append(start)
            offset = data.find(_LOCAL_HEADER, offset + 4)
    return offsets


_LOCAL_HEADER = b"PK\x03\x04"


def _stored_bytes(file: Path, archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> bytes:
    """An entry's bytes as stored, read past its local header (torch.save stores entries uncompressed), without the
    CRC-32 check that ``ZipFile.read`` makes: the globals of a bit-flipped pickle are read too. A compressed entry
    (not torch.save's) goes through ``ZipFile.read``."""
    if info.compress_type != zipfile.ZIP_STORED:
        return archive.read(info)
    with open(file, "rb") as f:
        f.seek(info.header_offset)
        header = f.read(30)
        if len(header) < 30 or header[:4] != b"PK\x03\x04":
            raise zipfile.BadZipFile(f"no local header for {info.filename}")
        name_length, extra_length = struct.unpack("<HH", header[26:30])
        f.seek(info.header_offset + 30 + name_length + extra_length)
        return f.read(info.compress_size)


def _named_globals(stream: IO[bytes], named: list[tuple[str, str]]) -> bool:
    """Append (module, name) of every global one pickle names to ``named``, read with :func:`pickletools.genops` and
    a symbolic stack that tracks only strings (for ``STACK_GLOBAL``); True if the pickle ran to its STOP, False if it
    stopped parsing (cut short, or not a pickle)."""
    mark, other = object(), object()
    stack: list[Any] = []
    memo: dict[Any, Any] = {}
    try:
        for op, arg, _ in pickletools.genops(stream):
            name = op.name
            if name in ("GLOBAL", "INST"):
                module, _, attr = str(arg).partition(" ")
                named.append((module, attr))
            elif name == "STACK_GLOBAL":
                top, below = (stack.pop() if stack else other), (stack.pop() if stack else other)
                stack.append(other)
                named.append((below, top) if isinstance(below, str) and isinstance(top, str) else _UNCHECKABLE)
                continue
            elif name in ("EXT1", "EXT2", "EXT4"):
                named.append((f"<extension code {arg}>", ""))
            if name in _STRING_OPS:
                stack.append(arg if isinstance(arg, str) else other)
            elif name in ("GET", "BINGET", "LONG_BINGET"):
                stack.append(memo.get(arg, other))
            elif name in ("PUT", "BINPUT", "LONG_BINPUT"):
                memo[arg] = stack[-1] if stack else other
            elif name == "MEMOIZE":
                memo[len(memo)] = stack[-1] if stack else other
            elif name == "DUP":
                stack.append(stack[-1] if stack else other)
            else:
                before = op.stack_before
                if pickletools.stackslice in before:  # everything down to the last MARK, then what lies below it
                    while stack and stack.pop() is not mark:
                        pass
                    count = before.index(pickletools.markobject)
                else:
                    count = len(before)
                del stack[max(0, len(stack) - count):]
                stack.extend(mark if item is pickletools.markobject else other for item in op.stack_after)
    except (ValueError, EOFError, struct.error, UnicodeDecodeError, OverflowError, MemoryError):
        return False
    return True


def checkpoints_newest_first(ckpt_dir: str | os.PathLike) -> list[Path]:
    """The ``*.ckpt`` of a checkpoint folder: ``last.ckpt``, then the others from the latest step back (the
    ``update=N`` or ``stepN`` in their name, else their modification time)."""
    ckpt_dir = Path(ckpt_dir)
    # not the hidden temporaries of a write a kill interrupted (.last.ckpt.<random>.tmp.ckpt)
    stored = [p for p in ckpt_dir.glob("*.ckpt") if p.name != "last.ckpt" and not p.name.startswith(".")]

    def step(p: Path) -> tuple[int, float]:
        match = re.search(r"update=(\d+)", p.name) or re.search(r"step=?(\d+)", p.name)
        return (int(match.group(1)) if match else -1, p.stat().st_mtime)

    last = [ckpt_dir / "last.ckpt"] if (ckpt_dir / "last.ckpt").is_file() else []
    return last + sorted(stored, key=step, reverse=True)


def newest_intact_checkpoint(ckpt_dir: str | os.PathLike, check: Callable[[Path], Any], flag: str = "--resume") \
        -> Path:
    """The newest checkpoint of ``ckpt_dir`` (:func:`checkpoints_newest_first`) for which ``check(path)`` (a safe
    load, plus whatever the caller verifies) raises no :class:`CheckpointLoadError`. A truncated or corrupted
    ``last.ckpt`` (a kill during a copy, a full disk) falls back to the one before it, with a warning naming both; a
    file that holds code (possibly crafted) stops the search instead: it is never skipped, so nothing resumes past it
    and overwrites it. ``flag`` starts the messages (``--resume``, ``--checkpoint``)."""
    candidates = checkpoints_newest_first(ckpt_dir)
    if not candidates:
        raise FileNotFoundError(f"{flag}: no checkpoint in {ckpt_dir} to resume from; start the run without "
                                "--resume, or pass --resume RUN_DIR of a run that wrote checkpoints")
    first_error: CheckpointLoadError | None = None
    for ckpt in candidates:
        try:
            check(ckpt)
        except CheckpointLoadError as exc:
            if exc.unsafe:
                raise CheckpointLoadError(exc.path, f"{exc}. {flag} stops here rather than use an older checkpoint: to "
                                          f"use the one before it, move {ckpt.name} out of {ckpt_dir} first",
                                          unsafe=True) from exc
            first_error = first_error or exc
            continue
        if first_error is not None:
            warnings.warn(f"{flag}: {first_error} Using {ckpt} instead, the newest checkpoint that reads back",
                          stacklevel=3)
        return ckpt
    assert first_error is not None
    raise first_error


def refuse_code_in(ckpt_dir: str | os.PathLike, resume_from: str | os.PathLike, flag: str = "--resume") -> None:
    """Raise :class:`CheckpointLoadError` for the first checkpoint of ``ckpt_dir`` (other than ``resume_from``) that
    holds code: a run resumed from a named checkpoint writes ``last.ckpt`` and the later checkpoints of
    ``ckpt_dir`` again, over such a file."""
    ckpt_dir, resume_from = Path(ckpt_dir), Path(resume_from)
    for other in checkpoints_newest_first(ckpt_dir) if ckpt_dir.is_dir() else []:
        code = globals_holding_code(other) if other.resolve() != resume_from.resolve() else []
        if code:
            raise CheckpointLoadError(other, f"{flag} {resume_from}: {holds_code_error(other, 'the checkpoint', code)}"
                                             f". The resumed run would write over it: move it out of {ckpt_dir} first",
                                      unsafe=True)


def _crc_failure(file: Path) -> str | None:
    """The first entry of a zip checkpoint whose bytes do not match the CRC-32 that torch.save stored in the archive,
    or None. torch.load itself never checks them, so a bit-flipped tensor would load as if it were intact. The
    archive is read once more for it; a zip whose index is broken is left to torch.load's own checks."""
    try:
        with zipfile.ZipFile(file) as archive:
            return archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return None


def _not_a_checkpoint(file: Path, what: str, reason: str) -> CheckpointLoadError:
    return CheckpointLoadError(
        file,
        f"{file} is truncated or is not a {what}: {reason}. Copy it again, or use another checkpoint (a run keeps "
        f"earlier ones in <run>/checkpoints)",
    )


def _starts_like_zip(file: Path) -> bool:
    with open(file, "rb") as f:
        return f.read(4) == _LOCAL_HEADER


def _weights_only_reason(message: str) -> str:
    """The ``WeightsUnpickler error`` part of torch's long message, on one line."""
    _, _, tail = message.partition("WeightsUnpickler error:")
    # never torch's advice around it (which includes loading the file with weights_only=False)
    tail = tail.split("Check the documentation of torch.load")[0] if tail else _first_sentence(message)
    return " ".join(tail.split()).rstrip(".") or "unreadable pickle data"


def _first_sentence(message: str) -> str:
    """torch's first sentence without its advice paragraphs (``PytorchStreamReader failed ...: failed finding
    central directory. This is an internal miniz error. ...``)."""
    line = " ".join(message.split())
    return line.split(". ")[0].rstrip(".")
