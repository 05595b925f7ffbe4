"""Head discovery: broken plugins are reported and skipped, unknown names list the installed heads, blocking,
checkpoint errors, and ``mvfm heads list``."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
import torch

from mvfm.cli import main
from mvfm.perception import head as head_module
from mvfm.perception import heads
from mvfm.registry import PluginError, PluginRegistry

BUILT_INS = ("dep", "det", "edges", "seg")


@pytest.fixture
def registry(monkeypatch) -> PluginRegistry:
    """A fresh head registry (discovery runs again; blocks do not leak into other tests)."""
    fresh = PluginRegistry("head", "mvfm.heads", "mvfm heads list", validate=head_module.validate_head_class)
    monkeypatch.setattr(heads, "HEADS", fresh)
    monkeypatch.delenv("MVFM_BLOCK", raising=False)
    return fresh


@pytest.fixture
def broken_plugins(tmp_path, monkeypatch, registry) -> PluginRegistry:
    """Two throwaway distributions on sys.path: one whose import raises, one pointing at a non-Head class."""
    (tmp_path / "mvfm_broken_head.py").write_text(
        "raise ImportError('needs a CUDA toolkit that is not here')\n"
    )
    (tmp_path / "mvfm_wrong_head.py").write_text("class NotAHead:\n    name = 'wrong'\n")
    for dist, name, target in (
        ("mvfm_broken_head", "broken", "mvfm_broken_head:BrokenHead"),
        ("mvfm_wrong_head", "wrong", "mvfm_wrong_head:NotAHead"),
    ):
        info = tmp_path / f"{dist}-0.0.1.dist-info"
        info.mkdir()
        (info / "METADATA").write_text(
            f"Metadata-Version: 2.1\nName: {dist.replace('_', '-')}\nVersion: 0.0.1\n"
        )
        (info / "entry_points.txt").write_text(f"[mvfm.heads]\n{name} = {target}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield registry
    for module in ("mvfm_broken_head", "mvfm_wrong_head"):
        sys.modules.pop(module, None)


def test_a_broken_plugin_is_reported_and_skipped_while_the_others_load(broken_plugins):
    assert {"broken", "wrong", *BUILT_INS} <= set(heads.available_heads())
    with pytest.warns(UserWarning) as warned:
        rows = {r.name: r for r in heads.describe_heads()}
    messages = sorted(str(w.message).split(":")[0] for w in warned)
    assert messages == ["skipping head 'broken'", "skipping head 'wrong'"]
    assert rows["broken"].distribution == "mvfm-broken-head" and rows["broken"].version == "0.0.1"
    assert rows["broken"].status.startswith("failed") and "CUDA toolkit" in rows["broken"].status
    assert (
        rows["wrong"].status.startswith("failed")
        and "subclass of mvfm.perception.head.Head" in rows["wrong"].status
    )
    assert all(rows[n].status == "ok" for n in BUILT_INS)
    assert rows["seg"].distribution == "mvfm-head-seg" and rows["seg"].ground_truth == ("semantic",)
    with pytest.raises(
        PluginError, match=r"head 'broken' from mvfm-broken-head .* failed to load: ImportError"
    ):
        heads.create_head("broken")
    assert isinstance(heads.create_head("edges", in_channels=8), head_module.Head)
    assert set(broken_plugins.failures()) == {"broken", "wrong"}


def test_mvfm_heads_list_shows_the_failure_and_every_other_head(broken_plugins, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the table reports failures; no warning spam on the terminal
        assert main(["heads", "list"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()[1:]}
    assert "failed: ImportError" in lines["broken"]
    for name in BUILT_INS:
        assert (
            f"mvfm-head-{name}" in lines[name]
            and "0.1.0" in lines[name]
            and lines[name].rstrip().endswith("ok")
        )
    assert "boxes" in lines["det"] and "semantic" in lines["seg"] and " 64 " in lines["dep"]


def test_an_unknown_head_lists_the_installed_ones(registry):
    with pytest.raises(PluginError) as err:
        heads.create_head("normals")
    message = str(err.value)
    assert "no head named 'normals'" in message and "mvfm heads list" in message
    for name in BUILT_INS:
        assert name in message


def test_unknown_constructor_arguments_name_the_accepted_ones(registry):
    with pytest.raises(ValueError, match=r"no argument 'channels'.*accepts: in_channels, embedding_channels"):
        heads.create_head("seg", channels=3)


def test_blocking_by_name_and_by_environment(registry, monkeypatch, capsys):
    registry.block("det")
    monkeypatch.setenv("MVFM_BLOCK", "seg, edges")
    assert [n for n in heads.available_heads() if n in BUILT_INS] == ["dep"]  # other installed heads aside
    with pytest.raises(PluginError, match="'det' is blocked"):
        heads.create_head("det")
    with pytest.raises(PluginError, match="'seg' is blocked"):
        heads.create_head("seg")
    assert {r.name: r.status for r in heads.describe_heads() if r.name in BUILT_INS} == {
        "dep": "ok",
        "det": "blocked",
        "edges": "blocked",
        "seg": "blocked",
    }
    registry.unblock("det")
    monkeypatch.delenv("MVFM_BLOCK")
    assert main(["heads", "list", "--block", "dep", "--block", "edges,seg"]) == 0
    status = {line.split()[0]: line.split()[-1] for line in capsys.readouterr().out.splitlines()[1:]
              if line.split()[0] in BUILT_INS}
    assert status == {"dep": "blocked", "det": "ok", "edges": "blocked", "seg": "blocked"}


def test_checkpoint_errors_say_what_is_wrong(registry, tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist; pretrain one with `mvfm pretrain"):
        heads.load_head_checkpoint(tmp_path / "missing.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="is not a head checkpoint"):
        heads.load_head_checkpoint(tmp_path / "garbage.pt")
    torch.save({"state_dict": {}}, tmp_path / "lightning.ckpt")
    with pytest.raises(ValueError, match="no 'format': 'mvfm.head' entry"):
        heads.load_head_checkpoint(tmp_path / "lightning.ckpt")
    edges = heads.create_head("edges", in_channels=8, hidden_channels=4)
    with pytest.raises(TypeError, match=r"extra\['step'\] holds a ndarray.*\.item\(\)"):
        heads.save_head_checkpoint(tmp_path / "bad.pt", edges, {"step": np.array(3)})
    assert not (tmp_path / "bad.pt").exists()
    path = heads.save_head_checkpoint(tmp_path / "sub" / "edges.pt", edges, {"backbone": "resnet18"})
    payload = torch.load(path, weights_only=True)
    assert payload["head"] == "edges" and payload["distribution"] == "mvfm-head-edges"
    assert payload["version"] == "0.1.0" and payload["hparams"]["hidden_channels"] == 4
    payload["head"] = "ghost"
    torch.save(payload, tmp_path / "ghost.pt")
    with pytest.raises(PluginError, match=r"holds head 'ghost'.*Installed: (cells, )?dep, det, edges, seg"):
        heads.load_head_checkpoint(tmp_path / "ghost.pt")
    payload["head"], payload["hparams"]["hidden_channels"] = "edges", 5
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(ValueError, match="do not fit head 'edges'"):
        heads.load_head_checkpoint(tmp_path / "mismatch.pt")


def test_the_cli_and_bench_modules_do_not_import_torch_at_import_time():
    code = textwrap.dedent(
        """
        import sys
        import mvfm.commands.heads, mvfm.bench.heads
        assert "torch" not in sys.modules, "torch imported at module import time"
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_mvfm_heads_show_lists_the_constructor_options_with_their_docs(registry, capsys):
    assert main(["heads", "show", "dep"]) == 0
    out = capsys.readouterr().out
    assert "distribution  mvfm-head-dep 0.1.0" in out and "ground truth  depth" in out
    assert "    mode = 'supervised'\n" in out and '``"supervised"`` on ground-truth depth' in out
    assert "    decoder_channels = (256, 128, 64, 32, 16)\n" in out
    assert main(["heads", "show", "normals"]) == 1
    assert "no head named 'normals'" in capsys.readouterr().err


@pytest.mark.parametrize("version,kind", [(99, "newer than the"), ("2", "not a"), (None, "not a")])
def test_a_head_checkpoint_format_it_does_not_read_names_the_command_that_writes_it(registry, tmp_path, version,
                                                                                     kind):
    edges = heads.create_head("edges", in_channels=8, hidden_channels=4)
    path = heads.save_head_checkpoint(tmp_path / "edges.pt", edges)
    payload = torch.load(path, weights_only=True)
    payload["format_version"] = version
    torch.save(payload, path)
    with pytest.raises(ValueError) as info:
        heads.load_head_checkpoint(path)
    assert str(info.value) == (f"{path} has head checkpoint format_version {version!r}, {kind} format this mvfm reads "
                               f"(1); upgrade mvfm, or write the head again with this one (`mvfm pretrain <target>` "
                               "writes <run>/<head>.pt)")
