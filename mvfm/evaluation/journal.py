"""An evaluation's journal: each finished episode is appended to ``<out>.partial.jsonl`` as it ends, so an ``rl eval``
that is killed continues where it stopped when it is started again with the same arguments.

The first line records what is evaluated (:func:`evaluation_key`: the agent, the checkpoint's sha256, the episode
set's digest, the step limit, the frame size, ...); every further line is one :class:`EpisodeResult`. A journal
whose first line records another evaluation is started over (one line says which fields differ), so results of two
evaluations are never mixed. The file is read as untrusted JSON: a line that is not an episode record of this
episode set stops the run with one line naming the file, the line and the fix; only a last line cut short (the
write a kill interrupted, without its newline) is dropped. The journal is locked (``flock``) while an evaluation
writes it, and deleted once the report is written.

Episodes are independent of the order they are played in (each agent reseeds its generator from the episode's
identity at reset, and a meta-learning agent starts each episode from its trained weights), so a resumed
evaluation reports what an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mvfm.evaluation.episodes import EvalEpisode
from mvfm.evaluation.metrics import ENDINGS, EpisodeResult

FORMAT = 1
SUFFIX = ".partial.jsonl"

_FIELD_TYPES: dict[str, tuple[type, ...]] = {
    "episode_index": (int,), "scene_id": (str,), "room_type": (str,), "target_name": (str,), "success": (bool,),
    "optimal_path_length_m": (int, float), "path_length_m": (int, float), "optimal_steps": (int,), "steps": (int,),
    "reward": (int, float), "inference_time_ms": (int, float), "spl_defined": (bool,),
    "inner_steps": (int, type(None)), "reported_spl": (int, float, type(None)), "ended_by": (str,),
    "final_min_steps": (int,),
}
_ADDED_FIELDS: dict[str, Any] = {f.name: f.default for f in dataclasses.fields(EpisodeResult)
                                 if f.name in ("ended_by", "final_min_steps")}
"""Fields a journal line of an earlier mvfm may lack, read as the record's own defaults."""
assert set(_FIELD_TYPES) == {f.name for f in dataclasses.fields(EpisodeResult)}, "journal fields out of date"


def journal_path(out: str | os.PathLike) -> Path:
    """Where the journal of the report ``out`` is kept: ``<out>.partial.jsonl``, beside it."""
    return Path(str(out) + SUFFIX)


def episodes_sha256(episodes: Sequence[EvalEpisode]) -> str:
    """A digest of the episode set: each episode's index, reset seed, options and room type, in order."""
    digest = hashlib.sha256()
    for ep in episodes:
        digest.update(repr((ep.index, ep.seed, ep.options, ep.room_type)).encode("utf-8"))
        digest.update(b"\n")
    return digest.hexdigest()


def evaluation_key(*, agent: str, checkpoint: str | None, episodes: Sequence[EvalEpisode], **settings: Any) -> dict:
    """What identifies an evaluation in its journal: ``agent``, the checkpoint file's sha256 (a checkpoint written
    again under the same name is another evaluation), the episode set's digest and ``settings`` (JSON values)."""
    import mvfm
    from mvfm.checksums import sha256_file

    return {"agent": agent, "checkpoint_sha256": sha256_file(checkpoint) if checkpoint else None,
            "episodes_sha256": episodes_sha256(episodes), "num_episodes": len(episodes), "mvfm": mvfm.__version__,
            **settings}


def _result(record: Any) -> EpisodeResult:
    """An :class:`EpisodeResult` from a journal line's object; ValueError names what is wrong."""
    if not isinstance(record, dict):
        raise ValueError(f"it is a JSON {type(record).__name__}, not an object")
    record = {**_ADDED_FIELDS, **record}
    missing = sorted(set(_FIELD_TYPES) - set(record))
    unknown = sorted(set(record) - set(_FIELD_TYPES))
    if missing or unknown:
        raise ValueError("; ".join(x for x in (missing and f"it lacks {', '.join(missing)}",
                                               unknown and f"it has unknown fields {', '.join(unknown)}") if x))
    for name, types in _FIELD_TYPES.items():
        value = record[name]
        if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
            raise ValueError(f"its {name} is {value!r}, not a {' or '.join(t.__name__ for t in types)}")
    if record["ended_by"] not in ("", *ENDINGS):
        raise ValueError(f"its ended_by is {record['ended_by']!r}, not one of {', '.join(ENDINGS)}")
    return EpisodeResult(**record)


class EvalJournal:
    """The journal of one evaluation (see the module): :meth:`open` locks it and reads the episodes it holds,
    :meth:`append` adds one as it ends, :meth:`remove` deletes it once the report is written.

    Args:
        path: the journal file (:func:`journal_path` of the report).
        key: what is evaluated (:func:`evaluation_key`).
        episodes: the episode set, for checking that each stored record is one of its episodes.
        restart: start over even when the journal holds episodes of this evaluation (``rl eval --restart``).
    """

    def __init__(self, path: str | os.PathLike, key: dict[str, Any], episodes: Sequence[EvalEpisode],
                 restart: bool = False) -> None:
        self.path = Path(path)
        self.key = json.loads(json.dumps(key))  # as it reads back
        self.indices = {ep.index for ep in episodes}
        if len(self.indices) != len(episodes):
            raise ValueError("the episode set repeats an episode index: an evaluation journal cannot tell its "
                             "episodes apart; give each episode its own index")
        self.restart = restart
        self.results: dict[int, EpisodeResult] = {}
        self._file: Any = None

    def open(self) -> EvalJournal:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(self.path, "a+b")  # noqa: SIM115 -- held open (and locked) until close()
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise RuntimeError(f"{self.path} is the journal of an evaluation another process is running into the "
                               "same report: wait for it to end, or give this one another --out") from None
        self._file = f
        try:
            self._read()
        except BaseException:
            self.close()
            raise
        return self

    def _read(self) -> None:
        f = self._file
        f.seek(0)
        data = f.read()
        if self.restart or not data:
            self._start_over()
            return
        lines = data.split(b"\n")
        cut = b"" if data.endswith(b"\n") else lines[-1]  # a write a kill interrupted
        lines = lines[:-1]
        try:
            header = json.loads(lines[0]) if lines else None
        except ValueError:
            header = None
        if not isinstance(header, dict) or header.get("format") != FORMAT or not isinstance(header.get("key"), dict):
            raise ValueError(f"{self.path} is not an mvfm evaluation journal (its first line is not the header "
                             f"mvfm writes): delete it, or give --restart, to evaluate from the first episode")
        if header["key"] != self.key:
            stored = header["key"]
            differ = sorted(k for k in set(stored) | set(self.key) if stored.get(k) != self.key.get(k))
            print(f"{self.path} is the journal of another evaluation (it differs in {', '.join(differ)}): "
                  "evaluating from the first episode", file=sys.stderr)
            self._start_over()
            return
        for number, line in enumerate(lines[1:], start=2):
            try:
                result = _result(json.loads(line))
                if result.episode_index not in self.indices:
                    raise ValueError(f"episode {result.episode_index} is not one of the evaluated episodes")
                if result.episode_index in self.results:
                    raise ValueError(f"episode {result.episode_index} is recorded twice")
            except ValueError as exc:
                raise ValueError(f"{self.path} line {number} is not an episode record of this evaluation: {exc}. "
                                 "Delete the file, or give --restart, to evaluate from the first episode") from None
            self.results[result.episode_index] = result
        if cut:
            f.truncate(len(data) - len(cut))

    def _start_over(self) -> None:
        self._file.truncate(0)
        self.results = {}
        self._write(json.dumps({"format": FORMAT, "key": self.key}, sort_keys=True))

    def _write(self, line: str) -> None:
        self._file.seek(0, os.SEEK_END)
        self._file.write(line.encode("utf-8") + b"\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def append(self, result: EpisodeResult) -> None:
        """Record a finished episode (written and fsynced before this returns)."""
        self._write(json.dumps(dataclasses.asdict(result)))
        self.results[result.episode_index] = result

    def ordered(self, episodes: Sequence[EvalEpisode]) -> list[EpisodeResult]:
        """The recorded results in the order of ``episodes`` (all of them must be recorded)."""
        return [self.results[ep.index] for ep in episodes]

    def remove(self) -> None:
        """Delete the journal (the report holds its episodes now) and release it."""
        self.path.unlink(missing_ok=True)
        self.close()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()  # releases the lock
            self._file = None

    def __enter__(self) -> EvalJournal:
        return self.open()

    def __exit__(self, exc_type: object, *exc: object) -> None:
        if exc_type is not None and not self.results and self._file is not None:
            self.path.unlink(missing_ok=True)  # an evaluation that failed before its first episode leaves nothing
        self.close()
