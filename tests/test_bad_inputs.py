"""Bad inputs a new user makes, each answered by exactly one ``mvfm: error:`` line naming the file or key and the fix:
typos, wrong types, broken YAML, durations, head lists, folders passed for files, truncated, bit-flipped
and crafted artefacts of every kind, a foreign backbone. No traceback, exit code 1, and no run folder left behind.

Everything here fails before training starts, so the file runs in seconds. The bad inputs whose answer needs a run
or a rendered scene are beside the code they exercise: a truncated last.ckpt that resume falls back past, two runs
starting at once on a fresh MLflow store, SIGTERM/SIGUSR1 mid-rollout and mid-fill (tests/rl/test_lifecycle.py); a
bit-flipped offline-cache rgb.npy (tests/envs/test_offline_cache_integrity.py); heads of separate runs and a head of a
foreign backbone at the model level (tests/rl/test_pretrained_heads.py); crafted checkpoints in every loader
(tests/test_safe_load.py, tests/evaluation/test_eval_safe_load.py, tests/rl/test_safe_resume.py,
tests/perception_train/test_pretrain_safe_resume.py).
"""

from __future__ import annotations

import json
import pickle

import pytest
import torch

from mvfm.cli import main
from tests.crafted import flip_bytes, one_line_error, write_crafted, write_payload, write_truncated
from tests.rl.conftest import TINY, TOY_ENV


def _fail(capsys, *argv: str) -> str:
    rc = main(list(argv))
    captured = capsys.readouterr()
    assert rc == 1, captured.err
    return one_line_error(captured.err)


def _fit(tmp_path, *extra: str) -> list[str]:
    return ["rl", "fit", "--env", TOY_ENV, *TINY, f"trainer.run_dir={tmp_path / 'runs'}", "trainer.max_steps=1",
            *extra]


def _no_run_folders(tmp_path) -> None:
    runs = tmp_path / "runs"
    assert not runs.exists() or not any(runs.iterdir()), sorted(p.name for p in runs.iterdir())


# -- config files and values ------------------------------------------------------------------------------------
# (id, the --config file's text or None, extra arguments, the exact line; {config} is the file's path)
CONFIG_CASES = [
    ("yaml-syntax", "rl: {num_envs: 2\ntrainer:\n  max_steps: 3\n", [],
     "config file {config}: YAML syntax error at line 2, column 8: did not find expected ',' or '}}'; fix the file "
     "there (YAML: `key: value`, one section per indented block, lists as [a, b], quotes around values with ':' or "
     "'#')"),
    ("yaml-list", "- rl\n- trainer\n", [],
     "config file {config}: its top level is a list, not a mapping of sections; write `section:` lines with indented "
     "`key: value` pairs under them (e.g. rl: {{num_envs: 2}})"),
    ("yaml-typo", "rl:\n  num_env: 2\n", [],
     "config file {config}: unknown config key 'rl.num_env'; valid keys of rl: num_envs, vector_env, overlap, "
     "start_method, rollout_steps, gamma, gae_tau, lr, value_coef, entropy_coef, max_grad_norm, meta, "
     "meta_every_steps, meta_lr, meta_first_order, meta_adapt, interaction_hidden, bootstrap_truncation, "
     "imitation_updates, imitation_epochs, imitation_beta_start, imitation_coef, curriculum_start_steps, "
     "curriculum_end_steps, curriculum_updates, feature_cache, feature_cache_mb, feature_table, feature_table_mb, "
     "feature_table_dir, feature_table_dir_mb"),
    ("yaml-type", "rl:\n  meta: maybe\n", [],
     "config file {config}: config key rl.meta must be bool (Value 'maybe' is not a valid bool (type str)); e.g. "
     "rl.meta=true"),
    ("override-type", None, ["rl.num_envs=abc"],
     "override 'rl.num_envs=abc': config key rl.num_envs must be int (Value 'abc' of type 'str' could not be "
     "converted to Integer); e.g. rl.num_envs=10"),
    ("max-time", None, ["--heads", "none", "trainer.max_time=soon"],
     "trainer.max_time='soon' is not a duration: write DD:HH:MM:SS, e.g. trainer.max_time=00:01:30:00 for 90 minutes "
     "(null: no limit)"),
    ("config-folder", None, ["--config", "{tmp}"],
     "config file {tmp} is a folder, not a YAML file (see configs/ for examples)"),
]


@pytest.mark.parametrize("text,extra,expected", [c[1:] for c in CONFIG_CASES], ids=[c[0] for c in CONFIG_CASES])
def test_bad_config_is_one_line_before_any_run_folder(tmp_path, capsys, text, extra, expected):
    config = tmp_path / "config.yaml"
    args = [a.format(tmp=tmp_path) for a in extra]
    if text is not None:
        config.write_text(text)
        args += ["--config", str(config)]
    line = _fail(capsys, *_fit(tmp_path, *args))
    assert line == "mvfm: error: " + expected.format(config=config, tmp=tmp_path)
    _no_run_folders(tmp_path)


def test_recipe_yaml_syntax_error(tmp_path, capsys):
    bad = tmp_path / "recipe.yaml"
    bad.write_text("trainer:\n  max_steps: [1\n")
    line = _fail(capsys, "pretrain", "seg", "--recipe", str(bad), "--runs-dir", str(tmp_path / "runs"))
    assert line.startswith(f"mvfm: error: recipe {bad}: YAML syntax error at line 3, column 1: ")
    _no_run_folders(tmp_path)


def test_reward_shaping_on_an_env_without_geodesic_distances_is_refused(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "env.reward_shaping_scale=1.0"))
    assert line == (f"mvfm: error: env {TOY_ENV!r} does not take env.reward_shaping_scale (the shaped reward needs the "
                    "env's geodesic distances: procroom, savn-offline and thor have them); set it to 0")
    _no_run_folders(tmp_path)


# -- head lists -------------------------------------------------------------------------------------------------
def test_a_head_named_twice_is_refused(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "--heads", "det,det"))
    assert line == "mvfm: error: --heads 'det,det' names det more than once: each head is fused once, e.g. --heads det"
    _no_run_folders(tmp_path)


def test_an_empty_head_list_is_refused_and_none_still_means_no_heads(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "--heads", ""))
    assert line == ("mvfm: error: --heads '' names no head: list the heads to fuse (e.g. --heads det,seg,dep; `mvfm "
                    "heads list`), or pass --heads none for plain A3C on f_im")
    line = _fail(capsys, *_fit(tmp_path, "--heads", "det,,seg"))
    assert line == ("mvfm: error: --heads 'det,,seg' has an empty entry: separate head names by single commas, e.g. "
                    "--heads det,seg,dep")
    from mvfm.commands.rl import parse_heads

    assert parse_heads("none") == [] and parse_heads(" det , seg ") == ["det", "seg"]
    _no_run_folders(tmp_path)


def test_duplicate_heads_in_the_config_are_refused(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "heads.names=[seg,det,seg]"))
    assert line == ("mvfm: error: heads.names names seg more than once: each head is fused once, e.g. "
                    "heads.names=[seg,det]")


def test_an_unknown_head_leaves_no_empty_run_folder(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "--heads", "dett"))
    assert "dett" in line
    _no_run_folders(tmp_path)


# -- names that become folders ------------------------------------------------------------------------------------
def _not_a_folder_name(what: str, name: str, problem: str, elsewhere: str) -> str:
    return (f"mvfm: error: {what} {name!r} is not a folder name ({problem}): it names a folder, so it must be one path "
            f"component, without '/' and other than '.', '..' or empty; to put the folder elsewhere, {elsewhere}")


@pytest.mark.parametrize("name,problem", [("../../../x", "it is a path, with '/'"), ("..", "it names the folder above "
                                          "the parent"), (".", "it names the parent folder itself"),
                                          ("ABSOLUTE", "it is an absolute path"), ("a/b", "it is a path, with '/'")],
                         ids=["dotdot-path", "dotdot", "dot", "absolute", "path"])
def test_a_run_name_stays_in_its_folder(tmp_path, capsys, name, problem):
    name = str(tmp_path / "elsewhere") if name == "ABSOLUTE" else name
    line = _fail(capsys, *_fit(tmp_path / "a" / "b", "--heads", "none", f"trainer.run_name={name}"))
    assert line == _not_a_folder_name("trainer.run_name", name, problem, "set trainer.run_dir=PATH, the folder of runs")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written, inside the run folder or out of it


def test_a_run_name_from_an_environment_variable_is_checked_once_resolved(tmp_path, capsys, monkeypatch):
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "trainer.run_name=${oc.env:HOME}"))
    assert line == _not_a_folder_name("trainer.run_name", str(home), "it is an absolute path",
                                      "set trainer.run_dir=PATH, the folder of runs")
    assert list(home.iterdir()) == []  # no checkpoints/ or csv/ in the home folder
    _no_run_folders(tmp_path)


def test_a_sweep_name_stays_in_its_folder(tmp_path, capsys):
    line = _fail(capsys, "ablate", "--models", "a3c", "--seeds", "0", "--name", "../escape", "--runs-dir",
                 str(tmp_path), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db")
    assert line == _not_a_folder_name("--name", "../escape", "it is a path, with '/'",
                                      "pass --runs-dir DIR (sweeps in DIR/ablate)")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_pretraining_run_name_stays_in_its_folder(tmp_path, capsys):
    line = _fail(capsys, "pretrain", "seg", "--run-name", "../../escape", "--runs-dir", str(tmp_path / "runs"),
                 "--tracking-uri", "none")
    assert line == _not_a_folder_name("--run-name", "../../escape", "it is a path, with '/'",
                                      "pass --runs-dir PATH (runs go to PATH/pretrain)")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_report_folder_named_by_its_experiment_stays_in_outputs(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = _fail(capsys, "report", "../../escape", "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db")
    assert line == _not_a_folder_name("experiment", "../../escape", "it is a path, with '/'", "pass --out PATH")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# -- a run folder is one run's, written by one process ----------------------------------------------------------------
def _earlier_run(run_dir) -> bytes:
    """A run folder as `rl fit` leaves it: a checkpoint (its contents do not matter: it is refused before any read)."""
    (run_dir / "checkpoints").mkdir(parents=True)
    torch.save({"global_step": 30, "mvfm": {}, "pytorch-lightning_version": "2.6.6"}, run_dir / "checkpoints" /
               "last.ckpt")
    return (run_dir / "checkpoints" / "last.ckpt").read_bytes()


def test_a_new_run_is_never_started_in_an_earlier_runs_folder(tmp_path, capsys):
    run = tmp_path / "runs" / "run"
    before = _earlier_run(run)
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "trainer.run_name=run"))
    assert line == (f"mvfm: error: trainer.run_name=run: {run} holds an earlier run (1 checkpoint in checkpoints/, e.g. "
                    f"last.ckpt); continue it with `mvfm rl fit --resume {run}`, or start a new run under a fresh "
                    "name, e.g. trainer.run_name=run-2")
    assert (run / "checkpoints" / "last.ckpt").read_bytes() == before
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints"]


def test_a_new_pretraining_run_is_never_started_in_an_earlier_runs_folder(tmp_path, capsys):
    run = tmp_path / "runs" / "pretrain" / "first"
    before = _earlier_run(run)
    line = _fail(capsys, "pretrain", "seg", "--run-name", "first", "--runs-dir", str(tmp_path / "runs"),
                 "--tracking-uri", "none")
    assert line == (f"mvfm: error: --run-name first: {run} holds an earlier run (1 checkpoint in checkpoints/, e.g. "
                    f"last.ckpt); continue it with `mvfm pretrain seg --resume {run}`, or start a new run under a "
                    "fresh name, e.g. --run-name first-2")
    assert (run / "checkpoints" / "last.ckpt").read_bytes() == before


def _in_use(what: str, folder, holder) -> str:
    return f"mvfm: error: {what} {folder} is in use by another process (process {holder.pid} on "


@pytest.mark.parametrize("resume", [False, True], ids=["new-run", "resume"])
def test_a_run_folder_in_use_is_refused_at_once(tmp_path, capsys, resume):
    from tests.concurrent import folder_held_by_another_process

    run = tmp_path / "runs" / "run"
    if resume:
        _earlier_run(run)
    with folder_held_by_another_process(run) as holder:
        line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "trainer.run_name=run",
                                   *(["--resume", str(run)] if resume else [])))
    assert line.startswith(_in_use("run folder", run, holder))
    assert line.endswith("one process writes a run folder at a time; wait for that one to end (or stop it), or start "
                         "this run under another name")
    assert sorted(p.name for p in run.iterdir()) == [".lock", *(["checkpoints"] if resume else [])]


def test_a_pretraining_run_folder_in_use_is_refused_at_once(tmp_path, capsys):
    from tests.concurrent import folder_held_by_another_process

    run = tmp_path / "runs" / "pretrain" / "first"
    with folder_held_by_another_process(run) as holder:
        line = _fail(capsys, "pretrain", "seg", "--run-name", "first", "--runs-dir", str(tmp_path / "runs"),
                     "--tracking-uri", "none")
    assert line.startswith(_in_use("run folder", run, holder))


def test_a_sweep_folder_in_use_is_refused_at_once(tmp_path, capsys):
    from tests.concurrent import folder_held_by_another_process

    sweep = tmp_path / "sweeps" / "t"
    with folder_held_by_another_process(sweep) as holder:
        line = _fail(capsys, "ablate", "--models", "a3c", "--seeds", "0", "--name", "t", "--out",
                     str(tmp_path / "sweeps"), "--tracking-uri", f"sqlite:///{tmp_path}/mlflow.db")
    assert line.startswith(_in_use("sweep folder", sweep, holder))
    assert sorted(p.name for p in sweep.iterdir()) == [".lock"] and not (tmp_path / "mlflow.db").exists()


# -- rl eval --checkpoint with a folder ------------------------------------------------------------------------
def test_eval_checkpoint_given_a_folder_without_checkpoints(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    line = _fail(capsys, "rl", "eval", "--checkpoint", str(tmp_path / "run"), "--tracking-uri", "none")
    assert line == (f"mvfm: error: --checkpoint {tmp_path / 'run'} is a folder without checkpoints/*.ckpt: pass a "
                    "checkpoint file (<run>/checkpoints/<name>.ckpt) or the run folder `mvfm rl fit` wrote (--sweep "
                    "RUN_DIR evaluates all of them)")


def test_eval_checkpoint_given_a_run_folder_picks_its_newest_intact_checkpoint(tmp_path, recwarn):
    from mvfm.evaluation.cli import checkpoint_in_folder

    ckpts = tmp_path / "run" / "checkpoints"
    ckpts.mkdir(parents=True)
    for update in (2, 4):
        torch.save({"global_step": update, "mvfm": {}, "pytorch-lightning_version": "2.6.6"},
                   ckpts / f"env_steps={update * 16}-update={update}.ckpt")
    write_truncated(ckpts / "last.ckpt")
    assert checkpoint_in_folder(str(tmp_path / "run")) == str(ckpts / "env_steps=64-update=4.ckpt")
    assert checkpoint_in_folder(str(ckpts)) == str(ckpts / "env_steps=64-update=4.ckpt")
    assert any("last.ckpt is truncated" in str(w.message) and "Using " in str(w.message) for w in recwarn)


def test_eval_checkpoint_folder_with_a_crafted_last_ckpt_is_refused(tmp_path, capsys):
    marker = tmp_path / "pwned"
    ckpt = write_crafted(tmp_path / "run" / "checkpoints" / "last.ckpt", marker)
    torch.save({"global_step": 2}, tmp_path / "run" / "checkpoints" / "env_steps=32-update=2.ckpt")
    line = _fail(capsys, "rl", "eval", "--checkpoint", str(tmp_path / "run"), "--tracking-uri", "none")
    assert (f"{ckpt} holds code: its pickle data names builtins.getattr, pathlib.Path, pathlib.PosixPath, which "
            "unpickling would call") in line
    assert not marker.exists()


@pytest.mark.parametrize("payload,how", [("posix.system", {}), ("subprocess.call", {}), ("builtins.eval", {}),
                                         ("builtins.exec", {"nested": True}), ("posix.system", {"protocol": 4})],
                         ids=["posix.system", "subprocess.call", "builtins.eval", "nested-exec", "stack-global"])
@pytest.mark.parametrize("command", ["eval", "fit"])
def test_a_crafted_last_ckpt_stops_the_run_and_is_kept(tmp_path, capsys, command, payload, how):
    # an intact older checkpoint lies beside it: neither `rl eval --checkpoint RUN_DIR` nor `rl fit --resume RUN_DIR`
    # may take it instead (a resume would then overwrite the crafted file, the evidence)
    marker = tmp_path / "pwned"
    run = tmp_path / "runs" / "run"
    ckpt = write_payload(run / "checkpoints" / "last.ckpt", marker, payload, **how)
    torch.save({"global_step": 2, "mvfm": {}, "pytorch-lightning_version": "2.6.6"},
               run / "checkpoints" / "env_steps=32-update=2.ckpt")
    crafted = ckpt.read_bytes()
    argv = (["rl", "eval", "--checkpoint", str(run), "--tracking-uri", "none"] if command == "eval"
            else _fit(tmp_path, "--heads", "none", "--resume", str(run)))
    line = _fail(capsys, *argv)
    flag = "--checkpoint" if command == "eval" else "--resume"
    assert line.startswith(f"mvfm: error: checkpoint{' to resume from' if command == 'fit' else ''} {ckpt} holds "
                           f"code: its pickle data names {payload}, which unpickling would call")
    assert line.endswith(f"{flag} stops here rather than use an older checkpoint: to use the one before it, move "
                         f"last.ckpt out of {run / 'checkpoints'} first")
    assert "weights_only" not in line and "truncated" not in line
    assert not marker.exists() and ckpt.read_bytes() == crafted
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints"]


def test_resume_from_a_named_older_checkpoint_never_writes_over_a_crafted_one(tmp_path, capsys):
    run = tmp_path / "runs" / "run"
    crafted = write_payload(run / "checkpoints" / "last.ckpt", tmp_path / "pwned")
    older = run / "checkpoints" / "env_steps=32-update=2.ckpt"
    torch.save({"global_step": 2, "mvfm": {}, "pytorch-lightning_version": "2.6.6"}, older)
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "--resume", str(older)))
    assert line.startswith(f"mvfm: error: --resume {older}: the checkpoint {crafted} holds code: its pickle data names "
                           "posix.system, ")
    assert line.endswith(f"The resumed run would write over it: move it out of {run / 'checkpoints'} first")
    assert sorted(p.name for p in run.iterdir()) == ["checkpoints"]


# -- resume targets -------------------------------------------------------------------------------------------------
def test_resume_of_a_folder_that_does_not_exist(tmp_path, capsys):
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "--resume", str(tmp_path / "nope")))
    assert line == (f"mvfm: error: --resume {tmp_path / 'nope'}: no such run folder; pass a folder under "
                    f"{tmp_path / 'runs'} (ls it) or a checkpoint file in its checkpoints/")


def test_resume_of_a_named_checkpoint_that_is_bit_flipped(tmp_path, capsys):
    ckpt = tmp_path / "run" / "checkpoints" / "env_steps=32-update=2.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"global_step": 2, "state_dict": {"w": torch.arange(4096.0)}}, ckpt)
    flip_bytes(ckpt)
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "--resume", str(ckpt)))
    assert line == (f"mvfm: error: {ckpt} is corrupted: its entry env_steps=32-update=2/data/0 fails the CRC-32 check "
                    "that torch.save stored with it (bytes changed on disk or in a copy). Copy it again, or use another "
                    "checkpoint (a run keeps earlier ones in <run>/checkpoints)")


def test_resume_of_a_checkpoint_that_is_not_from_rl_fit(tmp_path, capsys):
    ckpt = tmp_path / "run" / "checkpoints" / "head.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"state_dict": {"w": torch.zeros(2)}}, ckpt)
    line = _fail(capsys, *_fit(tmp_path, "--heads", "none", "--resume", str(ckpt)))
    assert line == (f"mvfm: error: {ckpt} is not an `mvfm rl fit` checkpoint (it has no 'mvfm' and Lightning entries): "
                    "pass a run folder of `mvfm rl fit` or a .ckpt from its checkpoints/")


# -- the error boundary itself --------------------------------------------------------------------------------------
def test_debug_shows_the_traceback(tmp_path):
    with pytest.raises(ValueError, match="is not a duration"):
        main(["--debug", *_fit(tmp_path, "trainer.max_time=soon")])
    with pytest.raises(ValueError, match="is not a duration"):
        main([*_fit(tmp_path, "trainer.max_time=soon"), "--debug"])


def test_unpickling_and_unexpected_errors_are_one_line():
    from mvfm.cli import error_line

    assert error_line(pickle.UnpicklingError("invalid load key, 'x'.")) == (
        "a file could not be unpickled (invalid load key, 'x'.): it is truncated, corrupted or not written by mvfm; "
        "copy it again or pass another file (--debug shows which load failed)")
    assert error_line(ZeroDivisionError("division by zero")) == (
        "ZeroDivisionError: division by zero (an unexpected error; rerun with --debug for the traceback)")
    assert error_line(ValueError("two\nlines")) == "two lines"


def test_an_unexpected_exception_in_a_command_is_one_line(monkeypatch, capsys):
    import mvfm.commands.rl as rl_command

    def boom(args):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(rl_command, "_fit", boom)
    # the parser binds the handler when it is built, so patch before main builds it
    line = _fail(capsys, "rl", "fit", "--heads", "none")
    assert line == ("mvfm: error: ZeroDivisionError: division by zero (an unexpected error; rerun with --debug for "
                    "the traceback)")


# -- artefacts of every kind: truncated, bit-flipped, crafted ---------------------------------------------------------
def _damage(path, how: str, marker) -> None:
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "bit-flipped":
        flip_bytes(path)
    else:
        write_crafted(path, marker)


DAMAGE_LINES = {
    "truncated": "{path} is truncated or is not a {what}: the zip archive torch.save writes ends early (its central "
                 "directory, at the end, is missing). Copy it again, or use another checkpoint (a run keeps earlier "
                 "ones in <run>/checkpoints)",
    "bit-flipped": "{path} is corrupted: its entry {entry} fails the CRC-32 check that torch.save stored with it (bytes "
                   "changed on disk or in a copy). Copy it again, or use another checkpoint (a run keeps earlier ones "
                   "in <run>/checkpoints)",
    "crafted": "{what} {path} holds code: its pickle data names builtins.getattr, pathlib.Path, pathlib.PosixPath, "
               "which unpickling would call (tensors and plain values need none of it); mvfm did not unpickle the "
               "file and nothing in it ran. It may be a crafted file: keep it aside to inspect it, and only load "
               "checkpoints you trust; if you wrote it, store plain values (dict, list, str, int, float, bool, "
               "tensors) instead",
}


@pytest.fixture(scope="module")
def pristine_runs(tmp_path_factory):
    from tests.rl.conftest import pretrained_runs

    return pretrained_runs(tmp_path_factory.mktemp("pretrained"))[0]


@pytest.mark.parametrize("how", list(DAMAGE_LINES))
@pytest.mark.parametrize("artefact,what", [("backbone.pt", "backbone checkpoint"), ("det.pt", "head checkpoint")])
def test_damaged_pretrained_checkpoints(tmp_path, capsys, pristine_runs, artefact, what, how):
    import shutil

    run = tmp_path / "all-1"
    shutil.copytree(pristine_runs / "all-1", run)
    marker = tmp_path / "pwned"
    _damage(run / artefact, how, marker)
    entry = None
    if how == "bit-flipped":
        import zipfile

        entry = zipfile.ZipFile(run / artefact).testzip()
    line = _fail(capsys, *_fit(tmp_path, "--heads", "det", "--pretrained", str(run)))
    assert line == "mvfm: error: " + DAMAGE_LINES[how].format(path=run / artefact, what=what, entry=entry)
    assert not marker.exists()
    _no_run_folders(tmp_path)


@pytest.mark.parametrize("how", list(DAMAGE_LINES))
def test_damaged_rl_checkpoint_for_eval(tmp_path, capsys, how):
    ckpt = tmp_path / "env_steps=32-update=2.ckpt"
    torch.save({"global_step": 2, "state_dict": {"w": torch.arange(8192.0)}}, ckpt)
    marker = tmp_path / "pwned"
    _damage(ckpt, how, marker)
    import zipfile

    entry = zipfile.ZipFile(ckpt).testzip() if how == "bit-flipped" else None
    line = _fail(capsys, "rl", "eval", "--checkpoint", str(ckpt), "--tracking-uri", "none")
    assert line == "mvfm: error: " + DAMAGE_LINES[how].format(path=ckpt, what="checkpoint", entry=entry)
    assert not marker.exists()


@pytest.mark.parametrize("content", [b"hello world, not a checkpoint", bytes(range(256)) * 20], ids=["text", "binary"])
def test_a_file_that_is_no_checkpoint_at_all(tmp_path, capsys, content):
    ckpt = tmp_path / "notes.ckpt"
    ckpt.write_bytes(content)
    line = _fail(capsys, "rl", "eval", "--checkpoint", str(ckpt), "--tracking-uri", "none")
    assert line.startswith(f"mvfm: error: {ckpt} is truncated or is not a checkpoint: ")
    assert line.endswith(". Copy it again, or use another checkpoint (a run keeps earlier ones in <run>/checkpoints)")
    reason = line.split("is not a checkpoint: ")[1]
    assert reason.startswith(("its bytes are neither", "its pickle data is not what torch.save writes")), reason


def test_bit_flipped_pretraining_checkpoint_on_resume(tmp_path, capsys):
    ckpt = tmp_path / "runs" / "pretrain" / "seg-1" / "checkpoints" / "last.ckpt"
    ckpt.parent.mkdir(parents=True)
    torch.save({"global_step": 3, "state_dict": {"w": torch.arange(8192.0)}}, ckpt)
    flip_bytes(ckpt)
    line = _fail(capsys, "pretrain", "seg", "--resume", str(ckpt.parent.parent), "--runs-dir", str(tmp_path / "runs"),
                 "--tracking-uri", "none")
    assert line.startswith(f"mvfm: error: {ckpt} is corrupted: its entry last/data/0 fails the CRC-32 check")


def test_pretrain_on_a_bit_flipped_backbone_leaves_no_run_folder(tmp_path, capsys, pristine_runs):
    import shutil

    backbone = tmp_path / "backbone.pt"
    shutil.copy(pristine_runs / "all-1" / "backbone.pt", backbone)
    flip_bytes(backbone)
    line = _fail(capsys, "pretrain", "seg", "--backbone", str(backbone), "--runs-dir", str(tmp_path / "runs"),
                 "--tracking-uri", "none")
    assert line.startswith(f"mvfm: error: {backbone} is corrupted: its entry ")
    assert not (tmp_path / "runs" / "pretrain").exists() or not any((tmp_path / "runs" / "pretrain").iterdir())


def test_latest_json_that_is_not_json(tmp_path, capsys):
    latest = tmp_path / "latest.json"
    latest.write_text('{"run": "runs/pretrain/all-1", ')
    line = _fail(capsys, *_fit(tmp_path, "--heads", "det", "--pretrained", str(latest)))
    assert line.startswith(f"mvfm: error: --pretrained {latest}: {latest} is not valid JSON (")
    assert line.endswith("run `mvfm pretrain` again to rewrite it, or pass the run folder (runs/pretrain/<run>)")


def test_latest_json_with_a_wrong_heads_map_is_one_line(tmp_path, capsys):
    latest = tmp_path / "latest.json"
    latest.write_text('{"backbone": "all-1/backbone.pt", "heads": ["all-1/det.pt"]}')
    line = _fail(capsys, *_fit(tmp_path, "--heads", "det", "--pretrained", str(latest)))
    assert line == (f"mvfm: error: --pretrained {latest}: {latest}: 'heads' must map head names to checkpoint files; "
                    "run `mvfm pretrain` again to rewrite it, or pass the run folder (runs/pretrain/<run>)")
    _no_run_folders(tmp_path)


def test_a_head_of_a_foreign_backbone(tmp_path, capsys, pristine_runs):
    import shutil

    run = tmp_path / "all-1"
    shutil.copytree(pristine_runs / "all-1", run)
    shutil.copy(pristine_runs / "foreign" / "edges.pt", run / "edges.pt")
    line = _fail(capsys, *_fit(tmp_path, "--heads", "edges", "--pretrained", str(run)))
    assert line.startswith(f"mvfm: error: head 'edges' ({run / 'edges.pt'}) was pretrained on backbone ")
    assert f"(run {pristine_runs / 'foreign'}), not on {run / 'backbone.pt'} (backbone " in line
    assert line.endswith("or set heads.allow_backbone_mismatch=true to fuse it anyway")
    _no_run_folders(tmp_path)


@pytest.mark.parametrize("text,problem", [
    ('{"episodes": [', "is not valid JSON (Expecting value: line 1 column 15 (char 14))"),
    ("[1, 2]", "is not an mvfm episode file (a JSON object with 'format_version' and an 'episodes' list)"),
], ids=["truncated", "a-list"])
def test_a_broken_episode_file(tmp_path, capsys, text, problem):
    episodes = tmp_path / "episodes.json"
    episodes.write_text(text)
    line = _fail(capsys, "rl", "eval", "--agent", "random", "--episodes-file", str(episodes), "--tracking-uri", "none")
    assert line == (f"mvfm: error: episode file {episodes} {problem}; write it again with `mvfm sim episodes --split "
                    f"test --out {episodes}`")


def _episode_file(path, episodes, format_version=1) -> str:
    path.write_text(json.dumps({"format_version": format_version, "split": "test", "seed": 0, "episodes": episodes}))
    return str(path)


GOOD_EPISODE = {"scene_id": "kitchen_27", "arrangement_seed": 12, "target": "microwave", "x_m": 1.0, "z_m": 2.25,
                "rotation_deg": 270, "horizon_deg": 0, "optimal_steps": 15, "optimal_path_length_m": 3.0177669529663693}


@pytest.mark.parametrize("change,problem", [
    ({"format_version": 2}, "has format_version 2, and this mvfm reads format_version 1"),
    ({"entry": {**GOOD_EPISODE, "x_m": "left"}}, ": episode 1 has x_m='left', which is not int or float"),
    ({"entry": {k: v for k, v in GOOD_EPISODE.items() if k != "target"}}, ": episode 1 lacks target"),
    ({"entry": {**GOOD_EPISODE, "scene_id": "attic_01"}},
     ": episode 1 names the room 'attic_01', which is no ProcRoom room (`mvfm sim rooms` lists them)"),
    ({"entry": {**GOOD_EPISODE, "target": "bathtub"}}, ": episode 1 has the target 'bathtub', which a kitchen does not "
                                                       "hold (targets: "),
    ({"entry": 7}, ": episode 1 is a JSON int, not an object"),
], ids=["format-version", "type", "missing", "room", "target", "not-an-object"])
def test_an_episode_file_names_the_file_the_episode_and_the_regenerate_command(tmp_path, capsys, change, problem):
    import json as json_

    episodes = [GOOD_EPISODE, change.get("entry", GOOD_EPISODE)]
    path = _episode_file(tmp_path / "episodes.json", episodes, change.get("format_version", 1))
    assert json_.loads(open(path).read())["episodes"][0] == GOOD_EPISODE
    line = _fail(capsys, "rl", "eval", "--agent", "random", "--episodes-file", path, "--tracking-uri", "none")
    assert line.startswith(f"mvfm: error: episode file {path}{'' if problem.startswith(':') else ' '}{problem}"), line
    assert line.endswith(f"; write it again with `mvfm sim episodes --split test --out {path}`"), line


def test_an_episode_that_cannot_be_played_names_its_file_and_index(tmp_path, capsys):
    path = _episode_file(tmp_path / "episodes.json", [GOOD_EPISODE, {**GOOD_EPISODE, "x_m": 100.0}])
    line = _fail(capsys, "rl", "eval", "--agent", "random", "--episodes-file", path, "--tracking-uri", "none",
                 "--frame-size", "16", "--max-steps", "1", "--quiet")
    assert line == (f"mvfm: error: episode 1 of {path} cannot be played: (100.0, 2.25) is not a reachable grid position "
                    "of kitchen_27:12; the file may be of another simulator version or env: write it again (`mvfm sim "
                    "episodes --out FILE` for ProcRoom), or remove that episode")


@pytest.mark.parametrize("out,problem", [
    ("folder", "--out {out} is a folder: give the path of a file, e.g. {out}/episodes.json"),
    ("a-file/episodes.json", "--out {out}: {tmp}/a-file is a file, not a folder; write the file elsewhere"),
], ids=["a-folder", "under-a-file"])
def test_sim_episodes_out_is_checked_before_sampling_and_names_no_temporary(tmp_path, capsys, monkeypatch, out,
                                                                           problem):
    import mvfm.envs.procroom.episodes as episodes

    def no_sampling(*args, **kwargs):
        raise AssertionError("sampled")

    monkeypatch.setattr(episodes, "room_episodes", no_sampling)
    (tmp_path / "folder").mkdir()
    (tmp_path / "a-file").write_text("x")
    target = tmp_path / out
    line = _fail(capsys, "sim", "episodes", "--rooms", "kitchen_01", "--num", "1", "--out", str(target))
    assert line == "mvfm: error: " + problem.format(out=target, tmp=tmp_path)
    assert ".tmp" not in line


def test_atomic_write_names_the_file_not_its_temporary(tmp_path):
    from mvfm.files import atomic_write

    (tmp_path / "folder").mkdir()
    with pytest.raises(IsADirectoryError) as info:
        with atomic_write(tmp_path / "folder", "w") as f:
            f.write("x")
    assert str(info.value) == f"cannot write {tmp_path / 'folder'} (Is a directory): it is a folder: give the path of " \
                              "a file to write"
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(OSError) as info:
        with atomic_write(tmp_path / "a-file" / "x.json", "w") as f:
            f.write("x")
    assert str(info.value).startswith(f"cannot write {tmp_path / 'a-file' / 'x.json'} (")
    assert ".tmp" not in str(info.value) and info.value.errno is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file", "folder"]
