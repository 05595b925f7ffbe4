"""Imitation of the shortest-path oracle (DAgger stage, then RL) through the same module and CLI as RL."""

from __future__ import annotations

import torch

from mvfm.cli import main
from mvfm.rl.build import probe_env
from tests.rl.test_fit import _fit_args
from tests.rl.test_targets import _go_to_target_rates, _module


def test_imitation_stage_reaches_the_oracle_success_rate():
    """Two targets in opposite directions (the oracle always succeeds): after a DAgger stage (beta 1 -> 0) the
    greedy policy succeeds on both, as the oracle does."""
    torch.manual_seed(0)
    updates = 150
    module = _module("rl.vector_env=sync", "rl.num_envs=8", "rl.rollout_steps=8", "rl.lr=0.005", "rl.meta=false",
                     "env.max_steps=12", f"rl.imitation_updates={updates}")
    env_info = probe_env(module.cfg.env)
    collector = module._collector()
    opt = module.configure_optimizers()
    agreement = []
    try:
        for update in range(updates):
            collector.expert_prob = module.imitation_beta(update)
            out = module.rollout_loss(collector.collect())
            agreement.append(float(out["oracle_agreement"]))
            opt.zero_grad()
            out["loss"].backward()
            opt.step()
    finally:
        collector.venv.close()
    assert sum(agreement[:5]) / 5 < 0.6 and sum(agreement[-10:]) / 10 > 0.85, agreement
    rates = _go_to_target_rates(module, env_info, episodes=20, greedy=True)
    assert rates == {1: 1.0, 2: 1.0}, rates


def test_imitation_then_rl_resumes_the_stage_and_the_counters(tmp_path):
    base = ("--heads", "none", "--no-meta")
    overrides = ("rl.vector_env=sync", "rl.imitation_updates=4", "env.options={length: 3, two_targets: true}")
    assert main([*_fit_args(tmp_path, *base, *overrides), "trainer.max_steps=3"]) == 0
    first = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert first["global_step"] == 3 and first["mvfm"]["stage"] == "imitation"
    assert first["mvfm"]["imitation_beta"] == 0.25  # linear from 1 to 0 over 4 updates: beta(3) = 1/4
    assert main([*_fit_args(tmp_path, *base, "--resume", *overrides), "trainer.max_steps=6"]) == 0
    second = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert second["global_step"] == 6 and second["mvfm"]["stage"] == "rl" and second["mvfm"]["imitation_beta"] is None
    assert second["mvfm"]["env_steps"] == 6 * 16
    assert all(int(s["step"]) == 6 for s in second["optimizer_states"][0]["state"].values())


def test_episodes_the_oracle_steered_are_kept_out_of_the_policy_success_rate():
    """With DAgger's beta = 1 every finished episode was acted by the oracle (share 1, all successes) and the
    policy-only rolling SR has no episode yet; with beta = 0 every episode is the policy's own and both rates agree."""
    from mvfm.rl.rollout import RollingEpisodes

    torch.manual_seed(0)
    module = _module("rl.vector_env=sync", "rl.num_envs=4", "rl.rollout_steps=8", "rl.meta=false", "env.max_steps=12")
    collector = module._collector()
    try:
        collector.expert_prob = 1.0
        steered = [e for _ in range(3) for e in collector.collect().episodes]
        collector.expert_prob = 0.0
        collector.collect()  # episodes begun under the oracle end here: not the policy's alone
        collector.collect()
        own = [e for _ in range(6) for e in collector.collect().episodes]
    finally:
        collector.venv.close()
    assert steered and all(e.expert_share == 1.0 and e.success for e in steered)
    rolling = RollingEpisodes(100)
    rolling.extend(steered)
    assert rolling.success_rate() == 1.0 and rolling.policy_success_rate() is None
    assert own and all(e.expert_share == 0.0 for e in own)
    rolling.extend(own)
    policy_only = RollingEpisodes(100)
    policy_only.extend(own)
    assert rolling.policy_success_rate() == policy_only.success_rate() < 1.0


def test_imitation_epochs_take_several_optimizer_steps_per_rollout_and_keep_the_update_counter(tmp_path):
    """rl.imitation_epochs=3: each imitation rollout gets 3 optimizer steps, each RL rollout 1; global_step, the
    stage and env_steps still count rollouts."""
    base = ("--heads", "none", "--no-meta")
    overrides = ("rl.vector_env=sync", "rl.imitation_updates=2", "rl.imitation_epochs=3",
                 "env.options={length: 3, two_targets: true}")
    assert main([*_fit_args(tmp_path, *base, *overrides), "trainer.max_steps=3"]) == 0
    ckpt = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 3 and ckpt["mvfm"]["stage"] == "rl" and ckpt["mvfm"]["env_steps"] == 3 * 16
    assert all(int(s["step"]) == 2 * 3 + 1 for s in ckpt["optimizer_states"][0]["state"].values())
