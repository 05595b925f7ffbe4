"""mvfm/files.py: the one atomic write and the run-folder helpers (claim, name check, existing run, lock)."""

from __future__ import annotations

import errno
import json
import os

import pytest

from mvfm.files import (
    RunDirInUse,
    RunDirLock,
    atomic_save,
    atomic_write,
    atomic_write_json,
    atomic_write_text,
    claim_run_dir,
    folder_name,
    refuse_existing_run,
    remove_temporaries,
)
from tests.concurrent import folder_held_by_another_process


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


@pytest.mark.parametrize("name,problem", [
    ("../../../x", "it is a path, with '/'"), ("/home/me", "it is an absolute path"), ("a/b", "it is a path, with '/'"),
    (".", "it names the parent folder itself"), ("..", "it names the folder above the parent"), ("", "it is empty"),
    ("a\0b", "it holds a NUL character"),
])
def test_a_folder_name_is_one_path_component(name, problem):
    with pytest.raises(ValueError) as info:
        folder_name(name, "trainer.run_name", "set trainer.run_dir=PATH")
    assert str(info.value) == (f"trainer.run_name {name!r} is not a folder name ({problem}): it names a folder, so it "
                               "must be one path component, without '/' and other than '.', '..' or empty; to put the "
                               "folder elsewhere, set trainer.run_dir=PATH")
    assert folder_name("seg-a3c-20260101-120000.v2", "--name", "pass --out") == "seg-a3c-20260101-120000.v2"


def test_an_earlier_run_is_refused_with_resume_and_a_fresh_name(tmp_path):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    refuse_existing_run(run, "trainer.run_name", "mvfm rl fit --resume x")  # no checkpoint: nothing to write over
    (run / "checkpoints" / ".last.ckpt.abc.tmp.ckpt").write_bytes(b"")  # a temporary is no checkpoint
    refuse_existing_run(run, "trainer.run_name", "mvfm rl fit --resume x")
    (run / "checkpoints" / "last.ckpt").write_bytes(b"")
    (tmp_path / "run-2").mkdir()
    with pytest.raises(FileExistsError) as info:
        refuse_existing_run(run, "trainer.run_name", f"mvfm rl fit --resume {run}")
    assert str(info.value) == (f"trainer.run_name=run: {run} holds an earlier run (1 checkpoint in checkpoints/, e.g. "
                               f"last.ckpt); continue it with `mvfm rl fit --resume {run}`, or start a new run under a "
                               "fresh name, e.g. trainer.run_name=run-3")
    with pytest.raises(FileExistsError, match=r"^--run-name run: .* e\.g\. --run-name run-3$"):
        refuse_existing_run(run, "--run-name", "mvfm pretrain all --resume x")


def test_a_locked_run_folder_refuses_a_second_holder_and_names_the_first(tmp_path):
    run = tmp_path / "run"
    with folder_held_by_another_process(run) as holder:
        for attempt in (RunDirLock(run).acquire, RunDirLock(run).check_free):
            with pytest.raises(RunDirInUse) as info:
                attempt()
            assert str(info.value).startswith(f"run folder {run} is in use by another process (process {holder.pid} "
                                              "on ")
            assert str(info.value).endswith("one process writes a run folder at a time; wait for that one to end (or "
                                            "stop it), or start this run under another name")
    with RunDirLock(run):  # released when its process ended
        with pytest.raises(RunDirInUse, match=f"in use by another process \\(process {os.getpid()} on "):
            RunDirLock(run, "sweep folder").acquire()  # a second lock in the same process is refused too
    RunDirLock(run).check_free()
    assert sorted(p.name for p in run.iterdir()) == [".lock"]


@pytest.mark.parametrize("before", ["nothing", "a line of an ended process"])
def test_a_refused_process_names_a_holder_that_writes_its_line_after_taking_the_lock(tmp_path, before, monkeypatch):
    """The holder takes the lock, then writes its line: a process refused in between waits for the line instead of
    naming nobody, or the ended process whose line the file still holds."""
    import socket
    import subprocess
    import sys

    monkeypatch.setattr(RunDirLock, "HOLDER_WAIT_S", 60.0)  # returns when the line comes; a loaded machine may be slow
    run = tmp_path / "run"
    run.mkdir()
    if before != "nothing":
        ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
        (run / ".lock").write_text(f"process {ended.stdout.strip()} on {socket.gethostname()}: an earlier run\n")
    code = ("import fcntl, os, socket, sys, time; fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT); "
            "fcntl.flock(fd, fcntl.LOCK_EX); print('locked', flush=True); time.sleep(0.5); "
            "line = f'process {os.getpid()} on {socket.gethostname()}: the late writer\\n'.encode(); "
            "os.pwrite(fd, line, 0); os.ftruncate(fd, len(line)); sys.stdin.read()")
    holder = subprocess.Popen([sys.executable, "-c", code, str(run / ".lock")], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirInUse) as info:
            RunDirLock(run).acquire()
        assert f"in use by another process (process {holder.pid} on {socket.gethostname()}: the late writer)" in str(
            info.value)
    finally:
        assert holder.stdin is not None
        holder.stdin.close()
        holder.wait(timeout=60)
    (run / ".lock").write_text("process 1 on elsewhere: " + "a long command " * 400 + "\n")
    with RunDirLock(run):  # the new holder's line is shorter than the file's: the rest is cut
        text = (run / ".lock").read_text()
        assert text.startswith(f"process {os.getpid()} on ") and "elsewhere" not in text and text.count("\n") == 1


def _fills_the_disk_after(size: int, torch_style: bool):
    """A writer that writes ``size`` bytes, then meets a full disk: as ``np.save`` reports it (the OSError), or as
    ``torch.save`` does (a RuntimeError raised while handling it)."""
    def save(f):
        f.write(b"x" * size)
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            if torch_style:
                raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598") from None
            raise
    return save


@pytest.mark.parametrize("torch_style", [False, True], ids=["oserror", "torch"])
def test_a_full_disk_is_one_error_naming_the_file_and_the_old_file_is_kept(tmp_path, torch_style):
    target = tmp_path / "last.ckpt"
    atomic_save(target, lambda f: f.write(b"good"))
    with pytest.raises(OSError) as info:
        atomic_save(target, _fills_the_disk_after(2_500_000, torch_style))
    assert info.value.errno == errno.ENOSPC
    message = str(info.value)
    assert message.startswith(f"no space left on the device of {tmp_path} to write {target}: the disk filled after "
                              "2.5 MB of it, and ")
    assert message.endswith("MB are free with the partial file removed; last.ckpt keeps what it held before (if it "
                            "existed). Free space there, or write to another disk")
    assert target.read_bytes() == b"good" and os.listdir(tmp_path) == ["last.ckpt"]


def test_the_temporaries_of_a_killed_writer_are_found_by_name(tmp_path):
    stale = [tmp_path / ".last.ckpt.k3x9.tmp.ckpt", tmp_path / ".env_steps=16-update=1.ckpt.a1.tmp.ckpt"]
    for path in stale:
        path.write_bytes(b"half")
    (tmp_path / "last.ckpt").write_bytes(b"ckpt")
    assert sorted(remove_temporaries(tmp_path, ".ckpt")) == sorted(stale)
    assert os.listdir(tmp_path) == ["last.ckpt"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
