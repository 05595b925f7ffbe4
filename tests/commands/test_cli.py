"""The CLI groups of mvfm/commands: each parses, lists what is installed and fails with one line, not a traceback."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mvfm.cli import main


def test_envs_list_shows_every_registered_env_with_its_gym_id(capsys):
    from mvfm.envs import ENVS

    assert main(["envs", "list"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].split()[:3] == ["name", "distribution", "gym"]
    for name in ENVS.names():
        assert any(line.startswith(name + " ") for line in out.splitlines()), name
    assert "mvfm/ProcRoom-v0" in out


@pytest.mark.parametrize("group", ["envs", "sim", "heads", "pretrain", "rl", "data", "bench", "demo"])
def test_every_group_has_help(group, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([group, "--help"])
    assert exit_.value.code == 0 and f"mvfm {group}" in capsys.readouterr().out


def test_a_bad_config_fails_with_one_line(tmp_path, capsys):
    assert main(["rl", "fit", "--config", str(tmp_path / "nothing.yaml")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("mvfm: error: config file") and "packaged:" in err and "Traceback" not in err


def test_help_imports_no_torch():
    code = "import sys; from mvfm.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n" \
           "assert 'torch' not in sys.modules, 'torch imported by mvfm --help'"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
