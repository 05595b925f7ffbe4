"""One trainer schema for both Lightning stages (:mod:`mvfm.run_engine`), and the old names of its keys."""

from __future__ import annotations

import dataclasses
import warnings

import pytest

from mvfm import run_engine
from mvfm.config_files import DeprecatedKeyWarning, field_docs
from mvfm.perception import recipe
from mvfm.rl import config
from mvfm.rl.config import FitConfig, from_dict, load_config, to_dict

OLD_OVERRIDES = {
    "trainer.max_updates=7": "trainer.max_steps=7",
    "trainer.checkpoint_every_updates=3": "trainer.checkpoint_every_n_steps=3",
    "trainer.log_every_updates=4": "trainer.log_every_n_steps=4",
    "trainer.mlflow_uri=sqlite:///x/m.db": "trainer.tracking_uri=sqlite:///x/m.db",
    "rl.seed=5": "trainer.seed=5",
    "rl.torch_threads=2": "trainer.num_threads=2",
}
"""Each old key as an override, beside the same setting under its new name."""


def test_both_stages_trainer_sections_share_one_schema():
    shared = {f.name for f in dataclasses.fields(run_engine.TrainerConfig)}
    assert shared >= {"max_steps", "checkpoint_every_n_steps", "log_every_n_steps", "seed", "num_threads",
                      "accelerator", "devices", "progress_bar", "tracking_uri"}
    for section in (config.TrainerConfig, recipe.TrainerConfig):
        assert issubclass(section, run_engine.TrainerConfig)
        docs = field_docs(section)
        assert all(docs.get(f.name) for f in dataclasses.fields(section)), section  # inherited keys keep their doc
    assert field_docs(config.TrainerConfig)["max_steps"] == "Stop after this many optimizer updates (across resumes)."
    assert field_docs(recipe.TrainerConfig)["tracking_uri"] == field_docs(run_engine.TrainerConfig)["tracking_uri"]
    # the stages' own defaults stay theirs
    assert (config.TrainerConfig().max_steps, recipe.TrainerConfig().max_steps) == (100_000, 2000)
    assert (config.TrainerConfig().accelerator, recipe.TrainerConfig().accelerator) == ("cpu", "auto")
    assert not {"seed", "torch_threads"} & {f.name for f in dataclasses.fields(config.RLConfig)}


def test_every_renamed_key_is_tested_here():
    assert set(FitConfig.renamed_keys) == {k.partition("=")[0] for k in OLD_OVERRIDES}


@pytest.mark.parametrize("old", list(OLD_OVERRIDES))
def test_an_old_key_as_an_override_loads_as_its_new_one_with_one_deprecation_line(old):
    new = OLD_OVERRIDES[old]
    with pytest.warns(DeprecatedKeyWarning) as caught:
        cfg = load_config("configs/tiny.yaml", [old])
    old_key, new_key = old.partition("=")[0], new.partition("=")[0]
    assert [str(w.message) for w in caught] == [
        f"override {old!r}: config key {old_key} is deprecated: use {new_key}"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the new name: no warning
        assert cfg == load_config("configs/tiny.yaml", [new])
    assert cfg != load_config("configs/tiny.yaml")


def test_old_keys_in_a_file_load_as_the_new_ones(tmp_path):
    (tmp_path / "old.yaml").write_text("defaults: [tiny]\nrl: {seed: 3, torch_threads: 1, num_envs: 3}\n"
                                       "trainer: {max_updates: 9, checkpoint_every_updates: 3, log_every_updates: 2,"
                                       " mlflow_uri: none}\n")
    (tmp_path / "new.yaml").write_text("defaults: [tiny]\nrl: {num_envs: 3}\ntrainer: {seed: 3, num_threads: 1, "
                                       "max_steps: 9, checkpoint_every_n_steps: 3, log_every_n_steps: 2, "
                                       "tracking_uri: none}\n")
    with pytest.warns(DeprecatedKeyWarning) as caught:
        old = load_config(str(tmp_path / "old.yaml"))
    assert len(caught) == 6 and all(str(w.message).startswith(f"config file {tmp_path / 'old.yaml'}: config key ")
                                    for w in caught)
    assert "config key rl.torch_threads is deprecated: use trainer.num_threads" in str(caught[-1].message)
    assert old == load_config(str(tmp_path / "new.yaml"))
    t = old.trainer
    assert (t.max_steps, t.checkpoint_every_n_steps, t.log_every_n_steps, t.seed, t.num_threads, t.tracking_uri) \
        == (9, 3, 2, 3, 1, None)


def test_a_file_with_an_old_key_and_its_new_one_set_differently_is_refused(tmp_path):
    (tmp_path / "both.yaml").write_text("trainer: {max_updates: 9, max_steps: 10}\n")
    with pytest.raises(ValueError) as caught:
        load_config(str(tmp_path / "both.yaml"))
    assert str(caught.value) == (f"config file {tmp_path / 'both.yaml'}: sets both trainer.max_updates=9 and "
                                 "trainer.max_steps=10; trainer.max_updates is the deprecated name of "
                                 "trainer.max_steps: keep trainer.max_steps only")
    (tmp_path / "moved.yaml").write_text("rl: {seed: 1}\ntrainer: {seed: 2}\n")
    with pytest.raises(ValueError, match=r"sets both rl.seed=1 and trainer.seed=2; .*keep trainer.seed only$"):
        load_config(str(tmp_path / "moved.yaml"))
    (tmp_path / "same.yaml").write_text("trainer: {max_updates: 9, max_steps: 9}\n")
    with pytest.warns(DeprecatedKeyWarning):
        assert load_config(str(tmp_path / "same.yaml")).trainer.max_steps == 9


def test_overrides_apply_in_their_order_whichever_name_each_uses():
    with pytest.warns(DeprecatedKeyWarning):
        assert load_config(None, ["trainer.max_updates=5", "trainer.max_steps=6"]).trainer.max_steps == 6
        assert load_config(None, ["trainer.max_steps=6", "trainer.max_updates=5"]).trainer.max_steps == 5


def test_a_stored_config_with_the_old_names_reads_back_silently():
    """What a checkpoint written before the renaming holds under ``mvfm.config``."""
    cfg = load_config("configs/tiny.yaml", ["trainer.seed=4", "trainer.num_threads=1"])
    stored = to_old_names(to_dict(cfg))
    assert "max_updates" in stored["trainer"] and "seed" in stored["rl"] and "max_steps" not in stored["trainer"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert from_dict(stored) == cfg
    assert from_dict(to_dict(cfg)) == cfg


def test_a_sweep_s_resolved_config_hash_is_the_one_recorded_before_the_renaming(tmp_path):
    """``mvfm ablate`` refuses to continue a sweep whose resolved config changed: renaming keys must not change it
    (the figures are the hashes of these files before the renaming)."""
    from mvfm.experiments.ablate import resolved_config_sha256

    assert resolved_config_sha256("configs/compare.yaml") == \
        "55018ff57ca002ac0cd59cbd9ea48fd5e58d62f53ec5a03ef244d72483f381d7"
    assert resolved_config_sha256("configs/cpu_nav.yaml") == \
        "ec15d413fd97e65d7cd92e34f54d11ceb690277698ae79793b58442c7f545dd2"


def test_recipes_take_the_shared_keys_under_the_same_names():
    r = recipe.load_recipe(None, ["trainer.tracking_uri=none", "trainer.num_threads=1", "trainer.seed=3"])
    assert (r.trainer.tracking_uri, r.trainer.num_threads, r.trainer.seed) == ("none", 1, 3)
    assert run_engine.tracking_off(r.trainer.tracking_uri) and run_engine.tracking_off(None)
    assert not run_engine.tracking_off("sqlite:///m.db")


def to_old_names(data: dict) -> dict:
    """A ``to_dict`` config as checkpoints stored it before the trainer keys were shared."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    trainer, rl = out["trainer"], out["rl"]
    for old, new in (("max_updates", "max_steps"), ("checkpoint_every_updates", "checkpoint_every_n_steps"),
                     ("log_every_updates", "log_every_n_steps"), ("mlflow_uri", "tracking_uri")):
        trainer[old] = trainer.pop(new)
    rl["seed"] = trainer.pop("seed")
    rl["torch_threads"] = trainer.pop("num_threads") or 0
    return out



def test_a_run_folder_is_refused_over_an_earlier_run_claimed_fresh_and_locked_until_the_run_ends(tmp_path):
    import contextlib

    from mvfm.files import RunDirInUse, RunDirLock

    earlier = tmp_path / "runs" / "a"
    (earlier / "checkpoints").mkdir(parents=True)
    (earlier / "checkpoints" / "last.ckpt").write_bytes(b"")
    with contextlib.ExitStack() as held:
        folder = run_engine.RunFolder(held, "--run-name", lambda run: f"mvfm pretrain seg --resume {run}")
        with pytest.raises(FileExistsError, match=r"^--run-name a: .* holds an earlier run \(1 checkpoint in "
                                                  r"checkpoints/, e.g. last.ckpt\); continue it with `mvfm pretrain "
                                                  r"seg --resume .*a`"):
            folder.name(earlier)
    with contextlib.ExitStack() as held:
        run = run_engine.RunFolder(held, "trainer.run_name", str).claim(tmp_path / "runs", "a")
        assert run == tmp_path / "runs" / "a-2" and run.is_dir()  # the name is taken: the next free one
        with pytest.raises(RunDirInUse):
            RunDirLock(run).check_free()
        (run / "checkpoints").mkdir()
        (run / "checkpoints" / ".last.ckpt.x1.tmp.ckpt").write_bytes(b"")  # a killed invocation's temporary
    RunDirLock(run).check_free()  # released with the run
    with contextlib.ExitStack() as held:
        assert run_engine.RunFolder(held, "trainer.run_name", str).resume(run) == run
        assert not list((run / "checkpoints").iterdir())
        with pytest.raises(RunDirInUse):
            RunDirLock(run).check_free()
