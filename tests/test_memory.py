"""Limits checked before memory is spent: the memory check, ProcRoom's frame size, ``sim render --size``."""

from __future__ import annotations

import pytest

from mvfm import memory
from mvfm.cli import main
from tests.crafted import one_line_error


def test_available_bytes_reads_meminfo_and_the_cgroup_limit(tmp_path, monkeypatch):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24000000 kB\nMemFree:  100 kB\nMemAvailable:   19000000 kB\n")
    monkeypatch.setattr(memory, "MEMINFO", meminfo)
    monkeypatch.setattr(memory, "CGROUP", tmp_path / "no-cgroup")
    assert memory.available_bytes() == 19_000_000 * 1024
    cgroup = tmp_path / "cgroup"
    cgroup.mkdir()
    (cgroup / "memory.max").write_text("8000000000\n")
    (cgroup / "memory.current").write_text("3000000000\n")
    monkeypatch.setattr(memory, "CGROUP", cgroup)
    assert memory.available_bytes() == 5_000_000_000  # the cgroup leaves less than the machine
    (cgroup / "memory.max").write_text("max\n")
    assert memory.available_bytes() == 19_000_000 * 1024
    monkeypatch.setattr(memory, "MEMINFO", tmp_path / "none")
    assert memory.available_bytes() is None


def test_require_is_one_line_naming_the_setting_and_the_fix(monkeypatch):
    monkeypatch.setattr(memory, "available_bytes", lambda: 2_000_000_000)
    memory.require(2_000_000_000, "x=1", "use less")  # fits exactly
    with pytest.raises(memory.NotEnoughMemoryError) as info:
        memory.require(30_000_000_000, "rl.num_envs=9 (9 envs)", "use fewer envs")
    assert str(info.value) == ("rl.num_envs=9 (9 envs) needs at least 30.0 GB of memory, but 2.0 GB are available on "
                               "this machine; use fewer envs")
    assert isinstance(info.value, ValueError)
    monkeypatch.setattr(memory, "available_bytes", lambda: None)
    memory.require(10**15, "x=1", "use less")  # unknown: nothing is refused


def test_procroom_refuses_a_frame_beyond_the_renderer_before_rendering():
    from mvfm.envs.procroom.env import ProcRoomEnv

    with pytest.raises(ValueError, match=r"^frame_size_px=100000 is larger than the largest frame the ProcRoom "
                                         r"renderer draws \(16384 px, OpenGL's renderbuffer limit\); use a smaller "
                                         r"frame size, e.g. frame_size_px=300$"):
        ProcRoomEnv(rooms=["kitchen_01"], frame_size_px=100000)
    with pytest.raises(ValueError, match=r"^frame_size_px=16385 is larger than "):
        ProcRoomEnv(rooms=["kitchen_01"], frame_size_px=16385)


def test_procroom_refuses_a_frame_the_memory_cannot_hold(monkeypatch):
    from mvfm.envs.procroom.env import ProcRoomEnv

    monkeypatch.setattr(memory, "available_bytes", lambda: 1_000_000_000)
    # 6000^2 px x (15 B of framebuffer + 4 B of RGBA and 4 B of depth read back + 3 B of RGB without alpha + 12 B +
    # 10 B of observation space) = 1.728 GB
    with pytest.raises(ValueError, match=r"^frame_size_px=6000 \(a 6000 x 6000 px frame of rgb, depth\) needs at "
                                         r"least 1.7 GB of memory, but 1.0 GB are available on this machine; use a "
                                         r"smaller frame size, e.g. frame_size_px=300$"):
        ProcRoomEnv(rooms=["kitchen_01"], frame_size_px=6000, modalities=("rgb", "depth"))
    monkeypatch.setattr(memory, "available_bytes", lambda: 50 * 1000 * 1000)
    ProcRoomEnv(rooms=["kitchen_01"], frame_size_px=1000, modalities=("rgb", "depth")).close()  # 48 MB fits


@pytest.mark.parametrize("size,reason", [
    (100000, "--frame-size-px=100000 is larger than the largest frame the ProcRoom renderer draws (16384 px"),
    (12000, "--frame-size-px=12000 (a 12000 x 12000 px frame of rgb, depth, semantic, instance) needs at least 5.0 GB of "
            "memory, but 4.0 GB are available on this machine; use a smaller frame size, e.g. --frame-size-px=300"),
    (8, "--frame-size-px must be an integer of at least 16 pixels (e.g. 64, 128, 300), got 8"),
])
def test_sim_render_checks_the_size_before_rendering(tmp_path, capsys, monkeypatch, size, reason):
    import mvfm.envs.procroom.renderer as renderer

    def no_render(*args, **kwargs):
        raise AssertionError("rendered")

    monkeypatch.setattr(memory, "available_bytes", lambda: 4_000_000_000)
    monkeypatch.setattr(renderer.Renderer, "render", no_render)
    out = tmp_path / "sheet.png"
    assert main(["sim", "render", "kitchen_01", "--frame-size-px", str(size), "--out", str(out)]) == 1
    line = one_line_error(capsys.readouterr().err)
    assert line.startswith(f"mvfm: error: {reason}"), line
    assert not out.exists()
