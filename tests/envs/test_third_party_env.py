"""A third-party env distribution (tests/envs/fixtures/mvfm_toy_env) installed into a temp site dir:
listed by ``mvfm envs list``, made by name and trained on by ``mvfm rl fit``, with no change to mvfm."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

FIXTURE = Path(__file__).parent / "fixtures" / "mvfm_toy_env"
MVFM = str(Path(sys.executable).with_name("mvfm"))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("third_party")
    src = root / "src"
    shutil.copytree(FIXTURE, src)  # building writes into the source tree: build a copy
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-index",
                    "--target", str(root / "site"), str(src)], check=True, capture_output=True, timeout=300)
    return root / "site"


def run(site, *cmd, cwd=None, timeout=300):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]),
           "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}
    return subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_listed_with_its_distribution(site):
    out = run(site, MVFM, "envs", "list")
    assert out.returncode == 0, out.stderr
    row = next(line for line in out.stdout.splitlines() if line.startswith("toy-corridor"))
    assert "mvfm-toy-env 0.1.0" in row and "Walk down a corridor" in row
    assert "toy-corridor" not in run(None, MVFM, "envs", "list").stdout  # not installed: not listed


def test_made_by_name_and_passes_the_shipped_env_check(site):
    code = (
        "import json, warnings, mvfm.envs\n"
        "from mvfm.contracts import check_navigation_env\n"
        "env = mvfm.envs.make('toy-corridor', frame_size_px=16, length=3)\n"
        "warnings.simplefilter('ignore'); check_navigation_env(env)\n"
        "obs, info = env.reset(seed=0)\n"
        "while True:\n"
        "    obs, r, term, trunc, info = env.step(env.oracle_action())\n"
        "    if term or trunc: break\n"
        "spec = mvfm.envs.ENVS.spec('toy-corridor')\n"
        "print(json.dumps({'success': info['success'], 'dist': spec.distribution, 'shape': list(obs['rgb'].shape)}))\n"
    )
    out = run(site, sys.executable, "-c", code)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result == {"success": True, "dist": "mvfm-toy-env", "shape": [16, 16, 3]}


@pytest.mark.skipif(importlib.util.find_spec("mvfm.rl.fit") is None, reason="mvfm rl fit is not there yet")
def test_trained_on_by_rl_fit(site, tmp_path):
    out = run(site, MVFM, "rl", "fit", "--env", "toy-corridor", "--heads", "none", "--no-meta",
              "env.frame_size_px=32", "model.backbone=resnet18", "rl.num_envs=1", "rl.vector_env=sync",
              "rl.rollout_steps=10", "trainer.max_steps=2", f"trainer.run_dir={tmp_path}", "trainer.tracking_uri=null",
              "trainer.progress_bar=false", "env.offline_cache_dir=null", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    summary = json.loads(out.stdout[out.stdout.index("{"):])
    assert summary["updates"] == 2 and summary["env_steps"] == 20
    assert all(Path(c).is_file() for c in summary["checkpoints"])
