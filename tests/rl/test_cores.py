"""The policy core registry (mvfm.rl.cores): built-ins, refusals by name, and a third-party core declared in the
``mvfm.cores`` entry-point group that `mvfm rl fit` trains and `mvfm rl eval` evaluates, with no change to mvfm."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mvfm.registry import PluginError
from mvfm.rl import cores
from mvfm.rl.model import Core, PolicyCore
from tests.rl.conftest import TINY

GRID_ENV = "tests.evaluation.fake_env:GridNavEnv"
"""A navigation env with the evaluated info keys, by import path (no registration in the subprocesses)."""

REPO = Path(__file__).resolve().parents[2]
MVFM = str(Path(sys.executable).with_name("mvfm"))

TOY_CORE = textwrap.dedent('''
    """A third-party policy core: the mean-pooled joint map and the previous action into an LSTM."""

    import torch
    import torch.nn.functional as F

    from mvfm.rl.model import Core, Linear, actor_critic, batched_linear


    class ToyCore(Core):
        def __init__(self, in_channels, map_hw, num_actions, target_dim, **widths):
            super().__init__(in_channels, map_hw, num_actions, target_dim, **widths)
            w = self.widths
            self.pool_fc = Linear(in_channels + num_actions, w.lstm_input_size)
            self.lstm, self.actor, self.critic = actor_critic(w.lstm_input_size, w.hidden_size, num_actions)

        def input_gates(self, joint_map, target_vec, prev_action):
            x = F.relu(self.pool_fc(torch.cat([joint_map.mean((2, 3)), prev_action], 1)))
            return batched_linear(x, self.lstm.weight_ih, self.lstm.bias)


    class NoGates(Core):
        pass
''')


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """A folder with the module ``mvfm_toy_core`` and its distribution's metadata, as pip would install them."""
    root = tmp_path_factory.mktemp("toy_core")
    (root / "mvfm_toy_core.py").write_text(TOY_CORE)
    info = root / "mvfm_toy_core-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mvfm-toy-core\nVersion: 0.1.0\n")
    (info / "entry_points.txt").write_text("[mvfm.cores]\ntoy-core = mvfm_toy_core:ToyCore\n"
                                           "no-gates = mvfm_toy_core:NoGates\n")
    return root


def run(site: Path, *cmd: str, cwd: Path) -> subprocess.CompletedProcess:
    path = os.pathsep.join([str(site), str(REPO), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=400)


def test_the_built_in_cores_are_registered_and_are_cores():
    assert {"mvfm", "a3c", "rpls", "sp", "tdrl"} <= set(cores.available_cores())
    assert cores.core_class("mvfm") is PolicyCore
    assert all(issubclass(cores.core_class(name), Core) for name in cores.BUILTIN_CORES)


def test_an_unknown_core_lists_the_installed_ones():
    with pytest.raises(PluginError, match=r"no policy core named 'lstm2'\. Installed: .*mvfm.*Run `mvfm models "
                                          r"cores`"):
        cores.core_class("lstm2")


def test_a_bad_core_is_refused_by_name():
    with pytest.raises(TypeError, match="must point at a subclass of mvfm.rl.model.Core"):
        cores.validate_core_class("plain", object)

    class NoGates(Core):
        pass

    class UnknownInput(PolicyCore):
        inputs = ("depth_map",)

    with pytest.raises(TypeError, match=r"'no-gates' \(.*NoGates\) does not define input_gates"):
        cores.validate_core_class("no-gates", NoGates)
    with pytest.raises(TypeError, match=r"declares unknown inputs \['depth_map'\]"):
        cores.validate_core_class("odd", UnknownInput)


def test_an_unknown_arch_in_a_config_names_the_key_and_the_cores():
    from mvfm.rl.config import load_config

    with pytest.raises(ValueError, match=r"model\.arch: unknown architecture 'lstm2'; choose from a3c, mvfm, rpls, "
                                         r"sp, tdrl \(`mvfm models cores`"):
        load_config(None, ["model.arch=lstm2"])


def test_a_third_party_core_is_listed_trained_and_evaluated(site, tmp_path):
    listed = run(site, MVFM, "models", "cores", cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    rows = {line.split()[0]: line for line in listed.stdout.splitlines()[1:] if line.strip()}
    assert rows["toy-core"].split()[1:4] == ["mvfm-toy-core", "0.1.0", "mvfm_toy_core:ToyCore"]
    assert rows["toy-core"].endswith(" ok") and rows["mvfm"].endswith(" ok")
    assert "failed: TypeError: policy core 'no-gates'" in rows["no-gates"]  # one broken core, the others work

    tiny = [o for o in TINY if not o.startswith("env.name=")]
    fit = run(site, MVFM, "rl", "fit", "--env", GRID_ENV, "--heads", "none", "--no-meta", *tiny, "model.arch=toy-core",
              "rl.num_envs=1", "rl.vector_env=sync", "trainer.max_steps=2", f"trainer.run_dir={tmp_path}",
              "trainer.run_name=toy", cwd=tmp_path)
    assert fit.returncode == 0, fit.stderr[-3000:]
    summary = json.loads(fit.stdout[fit.stdout.index("{"):])
    assert summary["updates"] == 2 and all(Path(c).is_file() for c in summary["checkpoints"])

    out = tmp_path / "eval.json"
    evaluated = run(site, MVFM, "rl", "eval", "--checkpoint", str(tmp_path / "toy"), "--env", GRID_ENV,
                    "--episodes", "2", "--max-steps", "5", "--out", str(out), "--tracking-uri", "none", "--quiet",
                    cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    report = json.loads(out.read_text())
    assert report["overall"]["num_episodes"] == 2 and all(1 <= e["steps"] <= 5 for e in report["episodes"])
