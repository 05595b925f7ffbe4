"""The wheel carries the configs and recipes: built, installed (no deps) into a scratch target, used from outside."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import mvfm, sys
from pathlib import Path
assert Path(mvfm.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve()), mvfm.__file__
from mvfm.rl.config import load_config
cfg = load_config("configs/tiny.yaml", ["model=tiny"])   # no configs/ here: the packaged config
assert cfg.env.rooms == ["kitchen_01", "bathroom_01"] and cfg.model.backbone == "resnet18", cfg
assert load_config("demo").trainer.max_steps == 1000
from mvfm.perception.recipe import default_recipe_path, load_recipe
assert load_recipe("pretrain/tiny.yaml").experiment == "pretrain-tiny"
assert load_recipe(default_recipe_path("all")).experiment == "pretrain-all"
from mvfm.cli import main
main(["rl", "fit", "--help"])
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(out), str(ROOT)], check=True, timeout=300, cwd=out)
    wheel = next(out.glob("mvfm-*.whl"))
    target = out / "target"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, timeout=300, cwd=out)
    return wheel, target


def test_wheel_holds_every_config_and_recipe(installed):
    wheel, _ = installed
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {str(p.relative_to(ROOT)) for p in (ROOT / "mvfm" / "configs").rglob("*.yaml")}
    shipped |= {str(p.relative_to(ROOT)) for p in (ROOT / "mvfm" / "recipes").rglob("*.yaml")}
    assert shipped and shipped <= names, shipped - names
    assert "mvfm/envs/procroom/data/episodes_test.json" in names


def test_installed_wheel_loads_configs_and_runs_the_cli_outside_the_checkout(installed, tmp_path):
    _, target = installed
    env = {**os.environ, "PYTHONPATH": str(target)}
    out = subprocess.run([sys.executable, "-c", PROBE, str(target)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "usage: mvfm rl fit" in out.stdout and "--config" in out.stdout
