"""mvfm/files.py: the one atomic write and the run-folder helper."""

from __future__ import annotations

import json
import os

import pytest

from mvfm.files import atomic_save, atomic_write, atomic_write_json, atomic_write_text, claim_run_dir


def test_atomic_write_replaces_the_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "out.json"
    atomic_write_json(target, {"a": 1}, indent=1)
    assert json.loads(target.read_text()) == {"a": 1} and target.read_text().endswith("\n")
    atomic_write_text(target, "second")
    assert target.read_text() == "second" and os.listdir(target.parent) == ["out.json"]
    assert oct(target.stat().st_mode & 0o777) == oct(0o666 & ~_umask())


def test_a_failed_write_keeps_the_old_file_and_removes_the_temp(tmp_path):
    target = tmp_path / "out.bin"
    atomic_save(target, lambda f: f.write(b"old"))
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_write(target) as f:
            f.write(b"half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["out.bin"]


def test_temp_files_keep_the_suffix_and_may_be_named(tmp_path):
    seen = []
    with atomic_write(tmp_path / "x.npy", prefix=".tmp-") as f:
        seen.extend(os.listdir(tmp_path))
        f.write(b"1")
    assert seen[0].startswith(".tmp-") and seen[0].endswith(".npy")
    with pytest.raises(ValueError, match="mode"):
        with atomic_write(tmp_path / "y", "a"):
            pass


def test_claim_run_dir_gives_each_run_its_own_folder(tmp_path):
    first, second = claim_run_dir(tmp_path, "run"), claim_run_dir(tmp_path, "run")
    assert (first.name, second.name) == ("run", "run-2") and first.is_dir() and second.is_dir()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
