"""``rl fit``'s status lines in a log file (mvfm.rl.lightning.StatusLines), driven by fake counters and a fake clock."""

from __future__ import annotations

import io
import math
from types import SimpleNamespace

from lightning.pytorch.callbacks import Timer

from mvfm.rl.lightning import StatusLines
from mvfm.rl.rollout import EpisodeStats, RollingEpisodes


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _episode(success: bool, oracle_share: float = 0.0) -> EpisodeStats:
    """A finished episode as the collector records one."""
    return EpisodeStats(success=success, length=20, episode_return=1.0 if success else -1.0,
                        spl=0.5 if success else 0.0, inner_steps=math.nan, expert_share=oracle_share)


def _run(beta=None, rank_zero=True, callbacks=()):
    trainer = SimpleNamespace(global_step=0, is_global_zero=rank_zero, callbacks=list(callbacks))
    module = SimpleNamespace(env_steps=0, episodes=RollingEpisodes(4), imitation_beta=lambda update: beta)
    return trainer, module


def _started(every: int, max_updates: int):
    """Status lines on a fake clock, with a run whose training has just started."""
    clock, out = _Clock(), io.StringIO()
    status = StatusLines(every=every, max_updates=max_updates, stream=out, clock=clock)
    trainer, module = _run()
    status.on_train_start(trainer, module)
    return clock, out, status, trainer, module


def test_one_line_per_interval_with_counters_rate_rolling_sr_and_eta():
    clock, out, status, trainer, module = _started(every=10, max_updates=100)
    for update in range(1, 21):
        clock.now += 1.0  # 1 s and 32 env steps per update
        trainer.global_step, module.env_steps = update, 32 * update
        if update == 12:
            module.episodes.extend([_episode(True)])
            assert "rolling SR 100.0% (last 1 episode)  " in status.line(trainer, module)
        if update == 15:
            module.episodes.extend([_episode(False), _episode(True)])
        status.on_train_batch_end(trainer, module, None, None, update - 1)
    lines = out.getvalue().splitlines()
    assert lines == [
        "rl fit: update 10/100 (10%)  env steps 320  32 env steps/s  rolling SR - (no episode has ended)  ETA 1m30s",
        "rl fit: update 20/100 (20%)  env steps 640  32 env steps/s  rolling SR 66.7% (last 3 episodes)  ETA 1m20s",
    ]
    module.episodes.extend([_episode(False), _episode(False)])  # 5 ended, the window keeps the last 4
    assert "rolling SR 25.0% (last 4 of 5 episodes)" in status.line(trainer, module)


def test_the_eta_leaves_out_the_fill_before_the_first_update():
    clock, out, status, trainer, module = _started(every=10, max_updates=100)
    for update in range(1, 11):
        clock.now += 600.0 if update == 1 else 2.0  # the first update waits for a 10-minute table fill
        trainer.global_step, module.env_steps = update, 32 * update
        status.on_train_batch_end(trainer, module, None, None, update - 1)
    assert out.getvalue().splitlines()[-1].endswith("ETA 3m00s")  # 90 updates at 2 s, not at (600 + 18) / 10 s


def test_the_nearest_limit_gives_the_eta_and_is_named():
    clock = _Clock()
    status = StatusLines(every=1, max_updates=1000, max_env_steps=400, stream=io.StringIO(), clock=clock)
    trainer, module = _run()
    status.on_train_start(trainer, module)
    clock.now += 10.0
    trainer.global_step, module.env_steps = 10, 100  # 990 updates at 1/s; 300 env steps at 10/s
    assert status.line(trainer, module).endswith("ETA 30s (max_env_steps)")

    class _TimeLeft(Timer):
        def time_remaining(self, stage="train"):
            return 12.0

    trainer.callbacks.append(_TimeLeft(duration="00:00:01:00"))
    assert status.line(trainer, module).endswith("ETA 12s (max_time)")


def test_a_resumed_run_estimates_from_its_own_rate_and_only_rank_zero_prints():
    clock, out = _Clock(), io.StringIO()
    status = StatusLines(every=5, max_updates=100, stream=out, clock=clock)
    trainer, module = _run(rank_zero=False)
    trainer.global_step, module.env_steps = 50, 5000  # restored from a checkpoint
    status.on_train_start(trainer, module)
    clock.now += 20.0
    trainer.global_step, module.env_steps = 55, 5500
    status.on_train_batch_end(trainer, module, None, None, 0)
    assert out.getvalue() == ""
    line = status.line(trainer, module)
    assert "update 55/100 (55%)" in line and "env steps 5,500  25 env steps/s" in line and line.endswith("ETA 3m00s")


def test_the_imitation_stage_shows_the_policys_own_sr():
    status = StatusLines(every=1, max_updates=10, stream=io.StringIO(), clock=_Clock())
    trainer, module = _run(beta=0.5)
    module.episodes.extend([_episode(True, oracle_share=0.4), _episode(False), _episode(True)])
    assert "rolling SR 66.7% (last 3 episodes)  imitation stage (oracle share 0.50, SR of the policy alone 50.0%)" \
        in status.line(trainer, module)


def test_a_batch_that_took_no_step_repeats_no_line():
    """The update a preemption skips (on every rank, under DDP) ends a batch without an optimizer step."""
    clock, out = _Clock(), io.StringIO()
    status = StatusLines(every=2, max_updates=10, stream=out, clock=clock)
    trainer, module = _run()
    status.on_train_start(trainer, module)
    for update in (1, 2, 2):
        clock.now += 1.0
        trainer.global_step, module.env_steps = update, 16 * update
        status.on_train_batch_end(trainer, module, None, None, 0)
    assert [line.split("  ")[0] for line in out.getvalue().splitlines()] == ["rl fit: update 2/10 (20%)"]
