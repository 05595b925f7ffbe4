"""The built-in RL env defaults build an env: `mvfm rl fit --heads det,seg,dep` and `--model D` without a config.

The defaults put ProcRoom in offline-graph mode (``env.offline_cache_dir``), which needs a finite set of
arrangements; ``env.fixed_arrangement`` left at None resolves to one arrangement per room there. Only the env is
built here (one probe, no reset, nothing rendered), never trained.
"""

from __future__ import annotations

import argparse

import pytest

from mvfm.cli import main
from mvfm.commands.rl import fit_overrides
from mvfm.rl.build import probe_env
from mvfm.rl.config import EnvConfig, load_config


def _fit_args(**flags) -> argparse.Namespace:
    args = dict(overrides=[], model=None, heads=None, env=None, pretrained=None, meta=None)
    return argparse.Namespace(**{**args, **flags})


@pytest.mark.parametrize("flags", [{"heads": "det,seg,dep"}, {"model": "D"}], ids=["heads", "model-D"])
def test_the_default_config_builds_its_env(flags, tmp_path):
    cfg = load_config(None, fit_overrides(_fit_args(**flags)))
    assert cfg.env == EnvConfig(), "the test must use the built-in env defaults"
    cfg.env.offline_cache_dir = str(tmp_path / "offline_cache")  # the default folder, moved out of the checkout
    info = probe_env(cfg.env)
    assert info.options["fixed_arrangement"] is True and info.options["offline_cache_dir"] == cfg.env.offline_cache_dir
    assert info.frame_hw == (EnvConfig.frame_size_px, EnvConfig.frame_size_px) and info.has_target
    assert not any(tmp_path.iterdir()), "building the env must not render anything"


@pytest.mark.parametrize("overrides,fixed", [
    ([], True),                                             # offline-graph mode: one arrangement per room
    (["env.offline_cache_dir=null"], False),                # rendered live: a fresh arrangement every episode
    (["env.options.arrangements_per_room=3"], False),       # offline-graph mode over a pool of 3
    (["env.fixed_arrangement=true", "env.offline_cache_dir=null"], True),
])
def test_fixed_arrangement_none_resolves_by_mode(overrides, fixed):
    assert load_config(None, overrides).env.resolved_fixed_arrangement() is fixed


def test_an_offline_graph_without_finite_arrangements_names_the_config_keys(tmp_path, capsys):
    cache = tmp_path / "offline_cache"
    code = main(["rl", "fit", "--heads", "det,seg,dep", "env.fixed_arrangement=false", f"env.offline_cache_dir={cache}",
                 "trainer.tracking_uri=null", f"trainer.run_dir={tmp_path / 'rl'}"])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1, err
    assert err.startswith("mvfm: error: offline-graph mode") and "Traceback" not in err
    for fix in ("env.fixed_arrangement=true", "env.options.arrangements_per_room=N", "env.offline_cache_dir=null"):
        assert fix in err, (fix, err)
    assert not (tmp_path / "rl").exists()
