"""`rl eval`'s journal: a killed evaluation continues from the episodes it finished and reports what an uninterrupted
one would; a journal of another evaluation, a cut last line and a corrupt line are handled as documented."""

from __future__ import annotations

import json

import pytest

from mvfm.evaluation import runner
from mvfm.evaluation.journal import EvalJournal, journal_path
from tests.evaluation.test_eval_cli import run_cli

ORACLE = ("--agent", "oracle", "--max-steps", "8")
"""The oracle, cut at 8 steps: 7 of the 12 episodes succeed."""
RANDOM = ("--agent", "random", "--seed", "3")
"""A sampling agent: its episodes' lengths depend on its generator."""


def _eval(fake_env_name, out, *extra: str, agent: tuple[str, ...] = ORACLE) -> dict:
    assert run_cli(["rl", "eval", *agent, "--env", fake_env_name, "--out", str(out), "--tracking-uri", "none",
                    "--quiet", *extra]) == 0
    return json.loads(out.read_text())


def _outcomes(report: dict) -> list[tuple]:
    """What an episode came to, without its wall time."""
    return [(e["episode_index"], e["scene_id"], e["success"], e["steps"], e["path_length_m"], e["spl"])
            for e in report["episodes"]]


class Killed(Exception):
    pass


def _played_and_killed_after(monkeypatch, n: int) -> list[int]:
    """Patch the runner so that episode ``n + 1`` raises (a kill); returns the indices of the episodes played."""
    played: list[int] = []
    real = runner.run_episode

    def run_episode(env, agent, episode, max_steps=runner.EVAL_MAX_STEPS):
        if n is not None and len(played) == n:
            raise Killed
        played.append(episode.index)
        return real(env, agent, episode, max_steps)

    monkeypatch.setattr(runner, "run_episode", run_episode)
    return played


@pytest.mark.parametrize(("agent", "workers"), [(ORACLE, 1), (RANDOM, 1), (RANDOM, 2)])
def test_a_killed_evaluation_continues_from_its_journal_and_reports_what_an_uninterrupted_one_does(
        tmp_path, fake_env_name, monkeypatch, capsys, agent, workers):
    whole = _eval(fake_env_name, tmp_path / "whole.json", agent=agent)
    assert whole["overall"]["num_episodes"] == 12
    if agent == ORACLE:
        assert whole["overall"]["success_rate"] == pytest.approx(7 / 12)  # a mixed record
    else:
        assert len({e["steps"] for e in whole["episodes"]}) > 3  # lengths the generator decides

    out = tmp_path / "cut.json"
    played = _played_and_killed_after(monkeypatch, 5)
    with pytest.raises(Killed):
        _eval(fake_env_name, out, agent=agent)
    assert len(played) == 5
    assert len(journal_path(out).read_text().splitlines()) == 1 + 5 and not out.exists()
    monkeypatch.undo()
    capsys.readouterr()
    again = _played_and_killed_after(monkeypatch, None)  # counts, never raises
    resumed = _eval(fake_env_name, out, "--workers", str(workers), agent=agent)
    assert "holds 5 of the 12 episodes of this evaluation: evaluating the other 7" in capsys.readouterr().err
    if workers == 1:  # (worker processes play their episodes out of sight of this process's patch)
        assert sorted(again) == sorted(set(range(12)) - set(played))
    assert _outcomes(resumed) == _outcomes(whole)
    assert resumed["overall"] == whole["overall"] and resumed["per_room_type"] == whole["per_room_type"]
    assert not journal_path(out).exists()  # the report holds the episodes now


def test_a_journal_of_another_evaluation_is_started_over_and_restart_ignores_a_matching_one(
        tmp_path, fake_env_name, monkeypatch, capsys):
    out = tmp_path / "r.json"
    _played_and_killed_after(monkeypatch, 4)
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    monkeypatch.undo()
    capsys.readouterr()

    played = _played_and_killed_after(monkeypatch, None)
    _eval(fake_env_name, out, agent=("--agent", "oracle", "--max-steps", "9"))  # another evaluation
    err = capsys.readouterr().err
    assert "is the journal of another evaluation (it differs in max_steps): evaluating from the first episode" in err
    assert len(played) == 12

    _played_and_killed_after(monkeypatch, 4)
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    monkeypatch.undo()
    played = _played_and_killed_after(monkeypatch, None)
    _eval(fake_env_name, out, "--restart")
    assert len(played) == 12 and "holds" not in capsys.readouterr().err


def test_a_cut_last_line_is_dropped_and_a_corrupt_line_is_one_error(tmp_path, fake_env_name, monkeypatch, capsys):
    out = tmp_path / "r.json"
    whole = _eval(fake_env_name, tmp_path / "whole.json")
    _played_and_killed_after(monkeypatch, 6)
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    monkeypatch.undo()
    path = journal_path(out)
    text = path.read_text()
    path.write_text(text + text.splitlines()[-1][:17])  # a write a kill interrupted
    capsys.readouterr()
    _played_and_killed_after(monkeypatch, 2)  # killed again: the next records follow the 6 whole ones
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    assert "holds 6 of the 12" in capsys.readouterr().err
    monkeypatch.undo()
    played = _played_and_killed_after(monkeypatch, None)
    assert _outcomes(_eval(fake_env_name, out)) == _outcomes(whole)
    assert len(played) == 4 and "holds 8 of the 12" in capsys.readouterr().err
    monkeypatch.undo()

    _played_and_killed_after(monkeypatch, 6)
    with pytest.raises(Killed):
        _eval(fake_env_name, out)
    monkeypatch.undo()
    lines = path.read_text().splitlines()
    record = json.loads(lines[3])
    for corrupt, reason in [
        ({**record, "success": 1}, "its success is 1, not a bool"),
        ({k: v for k, v in record.items() if k != "steps"}, "it lacks steps"),
        ({**record, "episode_index": 99}, "episode 99 is not one of the evaluated episodes"),
        (json.loads(lines[2]), f"episode {json.loads(lines[2])['episode_index']} is recorded twice"),
        ([1, 2], "it is a JSON list, not an object"),
    ]:
        path.write_text("\n".join([*lines[:3], json.dumps(corrupt), *lines[4:]]) + "\n")
        with pytest.raises(ValueError, match=f"line 4 is not an episode record of this evaluation: {reason}"):
            _eval(fake_env_name, out)
    path.write_text("not json\n" + "\n".join(lines[1:]) + "\n")
    with pytest.raises(ValueError, match="is not an mvfm evaluation journal .*delete it, or give --restart"):
        _eval(fake_env_name, out)
    assert _outcomes(_eval(fake_env_name, out, "--restart")) == _outcomes(whole)


def test_two_evaluations_into_one_report_are_refused(tmp_path, fake_env_name):
    from mvfm.evaluation.episodes import evaluation_episodes

    out = tmp_path / "r.json"
    episodes = evaluation_episodes(fake_env_name, "test", None, 0, None)
    with EvalJournal(journal_path(out), {"agent": "x"}, episodes):
        with pytest.raises(RuntimeError, match="journal of an evaluation another process is running .* another --out"):
            _eval(fake_env_name, out)
    with pytest.raises(ValueError, match="repeats an episode index"):
        EvalJournal(journal_path(out), {}, [episodes[0], episodes[0]])
