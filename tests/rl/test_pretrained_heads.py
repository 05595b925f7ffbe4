"""``rl fit --pretrained``: heads found through latest.json's ``heads`` map, and the head <-> backbone check
(bit-flipped, truncated and crafted backbone and head files: tests/test_bad_inputs.py)."""

from __future__ import annotations

import pytest
import torch

from mvfm.cli import main
from mvfm.rl.config import load_config
from tests.crafted import one_line_error
from tests.rl.conftest import TINY, TOY_ENV, pretrained_runs


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """:func:`pretrained_runs` once for the module (tests that change a run copy it first)."""
    from mvfm.perception.backbone import load_backbone_checkpoint, save_backbone_checkpoint

    root, heads, fingerprint, foreign = pretrained_runs(tmp_path_factory.mktemp("pretrained"))
    # `mvfm pretrain edges --backbone all-1/backbone.pt` exports the frozen backbone into its own run as well
    frozen, _ = load_backbone_checkpoint(root / "all-1" / "backbone.pt")
    save_backbone_checkpoint(frozen, root / "edges-1" / "backbone.pt")
    return root, heads, fingerprint, foreign


def _copy_of(root, run: str, tmp_path):
    import shutil

    return shutil.copytree(root / run, tmp_path / run)


def _build(pretrained, *extra):
    from mvfm.rl.build import build_model, probe_env

    cfg = load_config(None, [*TINY, "heads.names=[det,edges]", f"heads.pretrained={pretrained}", *extra])
    return build_model(cfg, probe_env(cfg.env))


@pytest.mark.parametrize("where", ["latest.json", "all-1", "edges-1"])
def test_heads_of_separate_runs_on_one_backbone_combine(runs, where):
    from mvfm.commands.rl import resolve_pretrained

    root, heads, _, _ = runs
    model = _build(resolve_pretrained(str(root / where)))
    for name in ("det", "edges"):
        for p, q in zip(model.heads[name].state_dict().values(), heads[name].state_dict().values()):
            assert torch.equal(p, q), name


def test_latest_json_without_the_head_says_how_to_pretrain_it(runs):
    root, _, _, _ = runs
    with pytest.raises(FileNotFoundError, match=r"latest.json maps no head 'seg' \(it maps det, edges\): pretrain it "
                                                r"on that backbone with `mvfm pretrain seg --backbone .*all-1/backbone.pt`"):
        _build(root / "latest.json", "heads.names=[det,seg]")


def _fit(tmp_path, pretrained, *extra):
    return ["rl", "fit", "--env", TOY_ENV, *TINY, "--heads", "edges", "--pretrained", str(pretrained),
            f"trainer.run_dir={tmp_path / 'rl'}", "trainer.max_steps=1", *extra]


def test_a_head_of_a_foreign_backbone_is_one_line_naming_both_runs(runs, tmp_path, capsys):
    root, _, fingerprint, foreign = runs
    run = _copy_of(root, "all-1", tmp_path)
    (run / "edges.pt").symlink_to(root / "foreign" / "edges.pt")
    assert main(_fit(tmp_path, run)) == 1
    line = one_line_error(capsys.readouterr().err)
    assert line == (
        f"mvfm: error: head 'edges' ({run / 'edges.pt'}) was pretrained on backbone {foreign} (run "
        f"{root / 'foreign'}), not on {run / 'backbone.pt'} (backbone {fingerprint}, run {run}): "
        f"pretrain it on this backbone (`mvfm pretrain edges --backbone {run / 'backbone.pt'}`), pass "
        "--pretrained of the run it came from, or set heads.allow_backbone_mismatch=true to fuse it anyway")
    assert not (tmp_path / "rl").exists() or not any((tmp_path / "rl").iterdir())
    with pytest.warns(UserWarning, match="heads.allow_backbone_mismatch: head 'edges'"):
        _build(run, "heads.names=[edges]", "heads.allow_backbone_mismatch=true")
