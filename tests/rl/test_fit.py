"""``mvfm rl fit`` end to end from the CLI, checkpoints, load_agent, resume, configs, DDP on 2 CPU processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mvfm.cli import main
from mvfm.rl.config import load_config
from tests.rl.conftest import TINY, TOY_ENV

REPO = Path(__file__).resolve().parents[2]


def _fit_args(tmp_path, *extra):
    """Flags first, then every key=value override (argparse collects the positionals in one run)."""
    flags, overrides, it = [], [], iter(extra)
    for a in it:
        if a.startswith("--"):
            flags.append(a)
            if a == "--heads" or (a == "--resume" and "=" not in a):
                nxt = next(it)
                (overrides if "=" in nxt else flags).append(nxt)
        else:
            overrides.append(a)
    return ["rl", "fit", "--env", TOY_ENV, *flags, *TINY, f"trainer.run_dir={tmp_path}", "trainer.run_name=run",
            "trainer.checkpoint_every_n_steps=2", *overrides]


def test_fit_cli_writes_checkpoints_and_the_agent_loads(tmp_path, capsys):
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    rc = main(_fit_args(tmp_path, "--heads", "none", "trainer.max_steps=4", f"trainer.tracking_uri={uri}",
                        "trainer.log_every_n_steps=2"))
    assert rc == 0
    out, err = capsys.readouterr()
    result = json.loads(out[out.index("{"):])
    assert result["updates"] == 4 and result["env_steps"] == 64
    # stderr is no terminal here, as in a log file: one status line per logging interval
    status = [line for line in err.splitlines() if line.startswith("rl fit: update ")]
    assert [line.split("  ")[:2] for line in status] == [["rl fit: update 2/4 (50%)", "env steps 32"],
                                                         ["rl fit: update 4/4 (100%)", "env steps 64"]], err
    assert all(" env steps/s  rolling SR " in line and "  ETA " in line for line in status)
    ckpts = sorted((tmp_path / "run" / "checkpoints").glob("*.ckpt"))
    names = sorted(p.name for p in ckpts)
    # every 2 updates, named by env steps (4 updates x 8 steps x 2 envs) and update, plus last.ckpt
    assert names == ["env_steps=32-update=2.ckpt", "env_steps=64-update=4.ckpt", "last.ckpt"], names
    assert (tmp_path / "mlflow.db").is_file()
    from mvfm.rl.agent import load_agent

    agent = load_agent(str(tmp_path / "run" / "checkpoints" / "env_steps=64-update=4.ckpt"))
    assert agent.env_config.name == TOY_ENV and agent.frame_size_px == 64 and agent.env_steps == 64
    from tests.rl.toy_env import ToyRoomEnv

    env = ToyRoomEnv(frame_size_px=64)
    obs, info = env.reset(seed=0)
    agent.reset(obs, info)
    actions = [agent.act(obs, info) for _ in range(7)]  # crosses an inner meta step (k = 6)
    assert all(0 <= a < 7 for a in actions)
    assert agent.state.tick == 7


def test_resume_continues_counters_and_optimizer_state(tmp_path):
    args = _fit_args(tmp_path, "--heads", "none", "--no-meta", "rl.vector_env=sync")
    assert main([*args, "trainer.max_steps=3", "trainer.log_every_n_steps=1"]) == 0
    first = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert first["global_step"] == 3 and first["mvfm"]["env_steps"] == 3 * 16
    assert main(_fit_args(tmp_path, "--heads", "none", "--no-meta", "--resume", "rl.vector_env=sync",
                          "trainer.max_steps=5", "trainer.log_every_n_steps=1")) == 0
    second = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert second["global_step"] == 5
    assert second["mvfm"]["env_steps"] == 5 * 16
    adam_first = first["optimizer_states"][0]["state"]
    adam_second = second["optimizer_states"][0]["state"]
    assert all(int(s["step"]) == 3 for s in adam_first.values())
    assert all(int(s["step"]) == 5 for s in adam_second.values()), "Adam restarted instead of continuing"
    assert second["mvfm"]["episodes_total"] >= first["mvfm"]["episodes_total"]
    names = sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("*.ckpt"))
    assert "env_steps=32-update=2.ckpt" in names and "env_steps=64-update=4.ckpt" in names
    # the first invocation's learning curve survives the resume, which writes its own
    first_csv, second_csv = (tmp_path / "run" / "csv" / "metrics.csv"), (tmp_path / "run" / "csv-2" / "metrics.csv")
    assert first_csv.read_text().count("\n") >= 2 and second_csv.is_file()


def test_resume_without_checkpoint_names_the_problem(tmp_path):
    rc = main(_fit_args(tmp_path, "--heads", "none", "--resume", str(tmp_path / "nothing")))
    assert rc == 1


def test_config_overrides_and_unknown_keys():
    cfg = load_config(None, ["rl.num_envs=3", "env.frame_size_px=64", "model=tiny", "heads.names=[seg]"])
    assert cfg.rl.num_envs == 3 and cfg.env.frame_size_px == 64 and cfg.model.backbone == "resnet18"
    assert cfg.heads.names == ["seg"]
    with pytest.raises(ValueError, match=r"unknown config key 'rl.num_env'.*num_envs"):
        load_config(None, ["rl.num_env=2"])
    with pytest.raises(ValueError, match=r"unknown config key 'bogus'.*env, model, heads, rl, trainer"):
        load_config(None, ["bogus.x=1"])
    with pytest.raises(ValueError, match="rl.meta_adapt.*choose from"):
        load_config(None, ["rl.meta_adapt=[lstmm]"])
    with pytest.raises(ValueError, match="no config model=huge"):
        load_config(None, ["model=huge"])
    tiny = load_config(str(REPO / "configs" / "tiny.yaml"), [])
    assert tiny.env.frame_size_px == 64 and tiny.rl.num_envs == 2


def test_fusion_channels_are_derived_from_the_heads():
    from mvfm.perception.backbone import Backbone
    from mvfm.rl.model import MVFMModel
    from tests.rl.conftest import TinyHead

    backbone = Backbone("resnet18")
    heads = {"a": TinyHead(embedding_channels=5), "b": TinyHead(embedding_channels=7)}
    model = MVFMModel(backbone, heads, (64, 64), 7, torch.randn(3, 50), hidden_size=16, lstm_input_size=16)
    assert model.fusion_in_channels == 12 and model.core.fusion.weight.shape[1] == 12
    assert all(s.split_ok for s in model.splits.values())
    # the frozen part: backbone and head trunks; trainable: the embedding convs and the policy
    assert not any(p.requires_grad for p in backbone.parameters())
    assert not any(p.requires_grad for h in heads.values() for p in h.trunk.parameters())
    assert all(p.requires_grad for h in heads.values() for p in h.embedding.parameters())
    rgb = torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8)
    parts = model.frozen_features(rgb)
    assert [tuple(p.shape) for p in parts] == [(2, 16, 4, 4), (2, 16, 4, 4)]  # the trunks' output is cached
    joint = model.embed(parts)
    direct = torch.cat([h.embed(backbone(backbone.normalize(rgb))) for h in heads.values()], 1)
    assert torch.allclose(joint, direct, atol=1e-5)
    baseline = MVFMModel(Backbone("resnet18"), {}, (64, 64), 7, None, hidden_size=16, lstm_input_size=16)
    assert baseline.fusion_in_channels == 1024 and baseline.core.target_embed is None


def test_feature_cache_is_bounded():
    from mvfm.rl.rollout import FeatureCache

    cache = FeatureCache(max_megabytes=1.0)
    item = (torch.zeros(1024, 64, dtype=torch.float16),)  # 128 KiB
    for i in range(20):
        cache.put(f"s{i}", item)
    assert len(cache) == 8 and cache.bytes <= 2**20
    assert cache.get("s0") is None and cache.get("s19") is not None


@pytest.mark.slow
def test_ddp_two_cpu_processes(tmp_path):
    """Two ranks (gloo) in one run folder, each stepping its own envs; DDP keeps their parameters identical."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    # no trainer.run_name: rank 0 names the folder and the rank it starts writes into that one
    args = [a for a in _fit_args(tmp_path / "runs", "--heads", "none", "--no-meta") if a != "trainer.run_name=run"]
    cmd = [sys.executable, "-m", "mvfm.cli", *args, "trainer.max_steps=3", "trainer.devices=2",
           "trainer.strategy=ddp", "rl.num_envs=2", "rl.vector_env=sync", "trainer.log_every_n_steps=1"]
    out = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout[out.stdout.index("{"):])
    run_dir = Path(result["run_dir"])
    assert [p for p in (tmp_path / "runs").iterdir()] == [run_dir]
    assert result["world_size"] == 2 and result["updates"] == 3
    assert result["env_steps"] == 3 * 8 * 2 * 2  # updates x rollout steps x envs x ranks
    ranks = [json.loads((run_dir / "ranks" / f"rank-{r}.json").read_text()) for r in (0, 1)]
    assert [r["env_seeds"] for r in ranks] == [[0, 1], [2, 3]]  # trainer.seed + the env's index in the whole run
    assert ranks[0]["rollouts_sha256"] != ranks[1]["rollouts_sha256"], "both ranks trained on the same rollouts"
    assert ranks[0]["parameters_sha256"] == ranks[1]["parameters_sha256"], "the ranks' parameters diverged"
    assert [r["updates"] for r in ranks] == [3, 3] and [r["env_steps"] for r in ranks] == [48, 48]
    # the counters are the run's: every rank's env steps and episodes
    assert result["episodes"] == ranks[0]["episodes"] + ranks[1]["episodes"]
    status = [line.split("  ")[:2] for line in out.stderr.splitlines() if line.startswith("rl fit: update ")]
    assert status == [[f"rl fit: update {u}/3 ({100 * u / 3:.0f}%)", f"env steps {32 * u}"] for u in (1, 2, 3)]
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=False)
    assert ckpt["global_step"] == 3 and ckpt["mvfm"]["env_steps"] == 96
    assert ckpt["mvfm"]["episodes_total"] == result["episodes"]


def test_pretrained_folder_is_loaded(tmp_path):
    from mvfm.perception.backbone import Backbone, save_backbone_checkpoint
    from mvfm.perception.heads import create_head, save_head_checkpoint
    from mvfm.rl.build import build_model, probe_env

    backbone = Backbone("resnet18")
    save_backbone_checkpoint(backbone, tmp_path / "backbone.pt")
    head = create_head("edges", in_channels=1024)
    save_head_checkpoint(tmp_path / "edges.pt", head)
    cfg = load_config(None, [*TINY, "model.backbone=resnet50", "heads.names=[edges]", f"heads.pretrained={tmp_path}"])
    model = build_model(cfg, probe_env(cfg.env))
    assert cfg.model.backbone == "resnet18", "the stored config names the pretrained architecture"
    for (name, p), q in zip(model.backbone.state_dict().items(), backbone.state_dict().values()):
        assert torch.equal(p, q), name
    for p, q in zip(model.heads["edges"].state_dict().values(), head.state_dict().values()):
        assert torch.equal(p, q)
    missing = load_config(None, [*TINY, "heads.names=[seg]", f"heads.pretrained={tmp_path}"])
    with pytest.raises(FileNotFoundError, match="seg.pt does not exist.*mvfm pretrain seg"):
        build_model(missing, probe_env(missing.env))


@pytest.mark.slow
def test_a_killed_run_resumes_from_its_last_checkpoint(tmp_path):
    """SIGKILL mid-run (no clean shutdown), then --resume: counters and Adam continue from last.ckpt."""
    import signal
    import time

    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    args = _fit_args(tmp_path, "--heads", "none", "--no-meta", "rl.vector_env=sync", "trainer.max_steps=100000")
    proc = subprocess.Popen([sys.executable, "-m", "mvfm.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpt_dir = tmp_path / "run" / "checkpoints"
    try:
        deadline = time.monotonic() + 240
        # a few checkpoints in: once update 8's checkpoint exists, last.ckpt holds update 6 at least (Lightning
        # writes the two files one after the other, so waiting for update 6's could kill between them)
        while not (ckpt_dir / "env_steps=128-update=8.ckpt").is_file():
            assert proc.poll() is None, "the run ended before it was killed"
            assert time.monotonic() < deadline, "no checkpoint after 240 s"
            time.sleep(0.2)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    # a SIGKILL can leave a torn temporary file, never a torn last.ckpt (checkpoints are written atomically)
    killed = torch.load(ckpt_dir / "last.ckpt", weights_only=False)
    step = killed["global_step"]
    assert step >= 6 and step % 2 == 0 and killed["mvfm"]["env_steps"] == step * 16
    assert main(_fit_args(tmp_path, "--heads", "none", "--no-meta", "--resume", "rl.vector_env=sync",
                          f"trainer.max_steps={step + 2}")) == 0
    resumed = torch.load(ckpt_dir / "last.ckpt", weights_only=False)
    assert resumed["global_step"] == step + 2 and resumed["mvfm"]["env_steps"] == (step + 2) * 16
    assert all(int(s["step"]) == step + 2 for s in resumed["optimizer_states"][0]["state"].values())


def test_pretrained_accepts_latest_json(tmp_path, monkeypatch):
    from mvfm.commands.rl import resolve_pretrained

    run = tmp_path / "runs" / "pretrain" / "all-1"
    run.mkdir(parents=True)
    (tmp_path / "runs" / "pretrain" / "latest.json").write_text(json.dumps({"run": str(run)}))
    assert resolve_pretrained(str(run)) == str(run)
    assert resolve_pretrained(str(tmp_path / "runs" / "pretrain" / "latest.json")) == str(run)
    monkeypatch.chdir(tmp_path)
    assert resolve_pretrained("latest") == str(run)
    (tmp_path / "runs" / "pretrain" / "latest.json").unlink()
    with pytest.raises(FileNotFoundError, match="run `mvfm pretrain all` first"):
        resolve_pretrained("latest")


def test_overrides_may_come_between_and_after_flags():
    from mvfm.cli import build_parser, parse

    args = parse(build_parser(), ["rl", "fit", "--heads", "none", "rl.num_envs=2", "--no-meta", "env.max_steps=9"])
    assert args.heads == "none" and args.meta is False
    assert args.overrides == ["rl.num_envs=2", "env.max_steps=9"]
    with pytest.raises(SystemExit):  # anything else left over is still an error
        parse(build_parser(), ["rl", "fit", "--heads", "none", "rl.num_envs=2", "--no-meta", "stray"])


def test_max_time_stops_cleanly_with_a_final_checkpoint(tmp_path, capsys):
    rc = main(_fit_args(tmp_path, "--heads", "none", "--no-meta", "rl.vector_env=sync", "trainer.max_steps=1000000",
                        "trainer.max_time=00:00:00:04", "trainer.checkpoint_every_n_steps=100000"))
    assert rc == 0
    out = capsys.readouterr().out
    result = json.loads(out[out.index("{"):])
    assert 0 < result["updates"] < 1000000
    last = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=False)
    assert last["global_step"] == result["updates"]


def test_fuse_backbone_adds_f_im_to_the_head_embeddings():
    from mvfm.perception.backbone import Backbone
    from mvfm.rl.model import MVFMModel
    from tests.rl.conftest import TinyHead

    torch.manual_seed(0)
    backbone = Backbone("resnet18", out_channels=32)
    heads = {"a": TinyHead(in_channels=32, embedding_channels=5)}
    model = MVFMModel(backbone, heads, (64, 64), 7, None, fuse_backbone=True, hidden_size=16, lstm_input_size=16)
    assert model.fusion_in_channels == 5 + 32 and model.core.fusion.weight.shape[1] == 37
    rgb = torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8)
    joint = model.embed(model.frozen_features(rgb))
    with torch.no_grad():
        f_im = backbone(backbone.normalize(rgb))
        direct = torch.cat([heads["a"].embed(f_im), f_im], 1)
    torch.testing.assert_close(joint, direct, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("name", ["rpls", "sp", "tdrl"])
def test_a_baseline_checkpoint_reloads_as_an_agent(tmp_path, name):
    """`rl fit --model NAME` writes a checkpoint that load_agent (what `rl eval --checkpoint` runs) rebuilds exactly,
    with no pretrained files or graph file, and the agent acts."""
    import shutil

    from mvfm.rl.agent import load_agent
    from tests.rl.conftest import MODEL_OVERRIDES
    from tests.rl.toy_env import ToyRoomEnv

    overrides, files = [], []
    for o in MODEL_OVERRIDES.get(name, []):  # a private copy of each file the model reads, deleted before reloading
        key, _, value = o.partition("=")
        if Path(value).is_file():
            value = shutil.copy(value, tmp_path / Path(value).name)
            files.append(Path(value))
        overrides.append(f"{key}={value}")
    assert main(_fit_args(tmp_path, f"--model={name}", "rl.vector_env=sync", "trainer.max_steps=1",
                          *overrides)) == 0
    ckpt = tmp_path / "run" / "checkpoints" / "last.ckpt"
    for path in files:
        path.unlink()
    agent = load_agent(str(ckpt))
    stored = torch.load(ckpt, weights_only=False)
    assert agent.config.model.arch == name
    state = agent.model.state_dict()
    assert state.keys() == {k[len("model."):] for k in stored["state_dict"]}
    assert all(torch.equal(v, stored["state_dict"][f"model.{k}"]) for k, v in state.items())
    if name == "sp":
        graph = json.loads((tmp_path / "run" / "scene_graph.json").read_text())
        assert graph["classes"] == ["mug", "bowl"] and stored["mvfm"]["scene_graph"]["classes"] == graph["classes"]
    env = ToyRoomEnv(frame_size_px=64, modalities=agent.modalities)  # TDRL's agent asks for the target image
    assert ("target_rgb" in agent.modalities) == (name == "tdrl")
    obs, info = env.reset(seed=0)
    agent.reset(obs, info)
    for _ in range(3):
        obs, _, _, _, info = env.step(agent.act(obs, info))


def test_embed_norm_puts_every_block_of_the_joint_map_at_unit_scale_whatever_a_tail_grows_to():
    """model.embed_norm: each head's embedding and f_im are normalised on their own, per frame (zero mean, unit
    variance), so a tail whose output grows 100x leaves the joint map's scale unchanged; without it that block
    dominates. No parameters are added (checkpoints without the option load into it)."""
    from mvfm.perception.backbone import Backbone
    from mvfm.rl.model import MVFMModel
    from tests.rl.conftest import TinyHead

    torch.manual_seed(0)
    backbone = Backbone("resnet18", out_channels=32)
    heads = {"a": TinyHead(in_channels=32, embedding_channels=5)}
    kwargs = dict(fuse_backbone=True, hidden_size=16, lstm_input_size=16)
    plain = MVFMModel(backbone, heads, (64, 64), 7, None, **kwargs)
    normed = MVFMModel(backbone, heads, (64, 64), 7, None, embed_norm=True, **kwargs)
    assert plain.state_dict().keys() == normed.state_dict().keys()
    rgb = torch.randint(0, 255, (3, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        for p in heads["a"].policy_parameters():
            p.mul_(100.0)
        parts = normed.frozen_features(rgb)
        joint, raw = normed.embed(parts), plain.embed(parts)
    for block in (joint[:, :5], joint[:, 5:]):
        flat = block.flatten(1)
        torch.testing.assert_close(flat.mean(1), torch.zeros(3), atol=1e-4, rtol=0)
        torch.testing.assert_close(flat.var(1, unbiased=False), torch.ones(3), atol=2e-2, rtol=0)  # eps 1e-5
    assert raw[:, :5].abs().mean() > 20 * raw[:, 5:].abs().mean()  # the grown block drowns f_im without it


@pytest.mark.parametrize("vector_env,what", [
    ("async", "rl.num_envs=10000 (10000 env worker processes of at least 40.0 MB each, and their 64 x 64 frames) "
              "needs at least 400.2 GB of memory, but 8.0 GB are available on this machine; use fewer envs, at most "
              "rl.num_envs=199 here"),
    ("sync", "rl.num_envs=10000000 (10000000 envs' 64 x 64 frames) needs at least 245.8 GB of memory, but 8.0 GB "
             "are available on this machine; use fewer envs, at most rl.num_envs=325520 here"),
])
def test_an_env_count_beyond_memory_is_refused_before_any_env_starts_and_leaves_no_run_folder(
        tmp_path, capsys, monkeypatch, vector_env, what):
    from mvfm import memory
    from mvfm.rl import envs
    from tests.crafted import one_line_error

    def out_of_memory(*args, **kwargs):  # what starting that many workers ends in, minutes later
        raise OSError(12, "Cannot allocate memory")

    monkeypatch.setattr(memory, "available_bytes", lambda: 8_000_000_000)
    monkeypatch.setattr(envs, "make_vector_env", out_of_memory)
    count = 10000 if vector_env == "async" else 10_000_000
    args = [a for a in _fit_args(tmp_path, "--heads", "none", "--no-meta", "trainer.max_steps=1",
                                 f"rl.vector_env={vector_env}", f"rl.num_envs={count}") if a != "trainer.run_name=run"]
    assert main(args) == 1
    assert one_line_error(capsys.readouterr().err) == f"mvfm: error: {what}"
    assert list(tmp_path.iterdir()) == []  # no run folder


TIMED_METRICS = {"train/env_steps_per_s", "train/update_s"}
"""The metrics that measure wall-clock time (docs/integrity.md, Determinism): the only ones two seeded runs differ in."""


def test_a_seeded_run_twice_gives_the_same_checkpoint_bytes_and_metrics(tmp_path):
    import csv
    import shutil

    def fit_once() -> Path:
        args = _fit_args(tmp_path / "runs", "--heads", "none", "trainer.max_steps=4", "trainer.log_every_n_steps=1",
                         "trainer.seed=5")
        assert main(args) == 0
        return tmp_path / "runs" / "run"

    first = tmp_path / "first"
    shutil.move(fit_once(), first)  # the second run writes the same paths, which checkpoints record
    second = fit_once()
    names = sorted(p.name for p in (first / "checkpoints").glob("*.ckpt"))
    assert names == ["env_steps=32-update=2.ckpt", "env_steps=64-update=4.ckpt", "last.ckpt"]
    for name in names:
        assert (first / "checkpoints" / name).read_bytes() == (second / "checkpoints" / name).read_bytes(), name
    rows = [list(csv.DictReader(open(run / "csv" / "metrics.csv"))) for run in (first, second)]
    assert len(rows[0]) == len(rows[1]) == 4
    differing = {k for a, b in zip(*rows) for k in a if a[k] != b[k]}
    assert differing <= TIMED_METRICS, differing
    assert float(rows[0][-1]["train/env_steps"]) == 64
