"""The frozen stack on an inference engine (``model.frozen_engine``): the auto choice and its record, named
engines, a missing package, tables filled on an engine and eager's tables bit for bit (no timed assertions)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from mvfm.perception import engines
from mvfm.rl.build import build_model, probe_env
from mvfm.rl.config import load_config
from mvfm.rl.features import FeatureTable, FrozenEngine, frozen_fingerprint
from tests.rl.conftest import TINY
from tests.rl.toy_env import ToyRoomEnv


@pytest.fixture
def auto(monkeypatch):
    """``auto`` as users get it (the test suite otherwise makes it eager)."""
    monkeypatch.delenv(engines.ENGINE_ENV, raising=False)


def _frames(tmp_path) -> str:
    tmp_path.mkdir(parents=True, exist_ok=True)
    return ToyRoomEnv(frame_size_px=64, width=2, length=3, frame_table_dir=str(tmp_path)).frame_table


class _TinyStack(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.conv = torch.nn.Conv2d(3, 8, 3, padding=1)
        self.head = torch.nn.Conv2d(8, 4, 1)

    def forward(self, x):
        f = torch.relu(self.conv(x))
        return f, self.head(f)


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).norm() / b.float().norm())


def test_pick_is_the_fastest_within_tolerance_and_eager_when_none_is_faster():
    measured = {"onnxruntime": {"speedup_vs_eager": 1.5, "rel_error_vs_eager": 1e-7},
                "openvino": {"speedup_vs_eager": 3.0, "rel_error_vs_eager": 2e-3},  # faster, but off tolerance
                "compile": {"unavailable": "no compiler"}}
    assert engines.pick(measured) == "onnxruntime"
    assert engines.pick(measured, ["openvino"]) == "eager"
    assert engines.pick({"onnxruntime": {"speedup_vs_eager": 0.7, "rel_error_vs_eager": 0.0}}) == "eager"


def test_auto_calibrates_records_its_choice_and_reuses_it_without_calibrating(auto, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    monkeypatch.setattr(engines, "AUTO_ENGINES", ("onnxruntime",))
    stack, x = _TinyStack().eval().requires_grad_(False), torch.randn(4, 3, 16, 16)
    first = engines.select("auto", stack, x, "tiny", threads=1, record_dir=tmp_path)
    assert first.calibrated and first.record is not None and first.record.parent == tmp_path
    record = json.loads(first.record.read_text())
    assert record["format"] == engines.RECORD_FORMAT and record["engine"] == first.engine
    assert record["engine"] == engines.pick(record["measured"])  # the fastest within tolerance, or eager
    onnx = record["measured"]["onnxruntime"]
    assert onnx["rel_error_vs_eager"] < 1e-5 and onnx["speedup_vs_eager"] > 0 and onnx["build_s"] > 0
    key = record["key"]
    assert (key["fingerprint"], key["input_shape"], key["threads"]) == ("tiny", [4, 3, 16, 16], 1)
    assert key["cpu"] and key["cpu_capability"] and key["candidates"] == {"onnxruntime": engines.version("onnxruntime")}
    with torch.inference_mode():
        assert engines.relative_error(first.call(x[:3]), stack(x[:3])) < 1e-5  # any batch size

    def no_calibration(*args, **kwargs):
        raise AssertionError("calibrated again")

    monkeypatch.setattr(engines, "calibrate", no_calibration)
    again = engines.select("auto", stack, x, "tiny", threads=1, record_dir=tmp_path)
    assert (again.engine, again.calibrated, again.record) == (first.engine, False, first.record)
    # another input shape (or threads, stack, CPU) is another key: calibrated for its own
    monkeypatch.undo()
    monkeypatch.delenv(engines.ENGINE_ENV, raising=False)
    monkeypatch.setattr(engines, "AUTO_ENGINES", ("onnxruntime",))
    other = engines.select("auto", stack, torch.randn(2, 3, 16, 16), "tiny", threads=1, record_dir=tmp_path)
    assert other.calibrated and other.record != first.record and len(list(tmp_path.glob("choice-*.json"))) == 2


def test_a_corrupt_record_is_named_ignored_and_recalibrated(auto, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    monkeypatch.setattr(engines, "AUTO_ENGINES", ("onnxruntime",))
    stack, x = _TinyStack().eval().requires_grad_(False), torch.randn(2, 3, 8, 8)
    first = engines.select("auto", stack, x, "tiny", threads=1, record_dir=tmp_path)
    assert first.record is not None
    first.record.write_text('{"format": "mvfm.engine_choice", "version": 1, "engine": "tens')  # cut short
    with pytest.warns(UserWarning, match=f"engine choice record {first.record} is unreadable .*calibrating again"):
        again = engines.select("auto", stack, x, "tiny", threads=1, record_dir=tmp_path)
    assert again.calibrated and json.loads(first.record.read_text())["engine"] == again.engine


def test_without_an_optional_engine_auto_is_eager_without_calibrating(auto, model, tmp_path, monkeypatch):
    monkeypatch.setattr(engines, "installed", lambda name: name in ("eager", "compile"))
    frames = _frames(tmp_path)
    table = FeatureTable(model, 64, disk_dir=str(tmp_path / "tables"), progress=False, engine="auto")
    table.table(frames)
    assert table.engine.engine == "eager" and table.table_engines == {"eager": 1}
    assert not (tmp_path / "tables" / "engines").exists()  # nothing calibrated, nothing recorded


@pytest.mark.parametrize("name, extra", [("onnxruntime", "mvfm[onnx]"), ("openvino", "mvfm[openvino]")])
def test_a_named_engine_that_is_not_installed_is_a_one_line_error_naming_its_extra(model, monkeypatch, name, extra):
    monkeypatch.setattr(engines, "installed", lambda n: n != name)
    with pytest.raises(engines.EngineUnavailable) as error:
        FeatureTable(model, 64, progress=False, engine=name)
    message = str(error.value)
    assert "\n" not in message and f"model.frozen_engine={name}" in message and f"pip install '{extra}'" in message
    with pytest.raises(ValueError, match="model.frozen_engine must be one of auto, eager, compile, onnxruntime"):
        load_config(None, [*TINY, "model.frozen_engine=tensorrt"])


def _eager_table_as_before_engines(model, frames_path: str) -> tuple[torch.Tensor, ...]:
    """The fill's recipe without engines: folded copy, f_im in float16, trunks on it, float16 parts, on the fill's
    threads."""
    from mvfm.rl.features import fill_threads
    from mvfm.rl.tables import fill_model

    filler, _ = fill_model(model)
    frames = torch.from_numpy(np.load(frames_path))
    threads = torch.get_num_threads()
    torch.set_num_threads(max(threads, fill_threads()))
    try:
        with torch.inference_mode():
            f_im = torch.cat([filler.frozen_backbone(frames[a:a + 64]).to(torch.float16)
                              for a in range(0, len(frames), 64)])
            parts = filler.frozen_from_f_im(f_im.float())
    finally:
        torch.set_num_threads(threads)
    return tuple(p.to(torch.float16) for p in parts)


def test_eager_fills_as_before_engines_on_the_models_own_forward_under_the_same_key(model, tmp_path, monkeypatch):
    """``eager`` is the fill of before engines: the model's own frozen forward (no engine is selected or built)
    and the key of the tables stored then (no engine entry), so they are reused and refilled the same."""
    def no_engine(*args, **kwargs):
        raise AssertionError("an engine was selected or built")

    monkeypatch.setattr(engines, "select", no_engine)
    monkeypatch.setattr(engines, "build", no_engine)
    frames = _frames(tmp_path)
    store = tmp_path / "tables"
    table = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="eager")
    filled = table.table(frames)
    (side,) = store.glob("*.json")
    meta = json.loads(side.read_text())
    assert "engine" not in meta["key"] and meta["engine"] == "eager" and table.table_engines == {"eager": 1}
    for got, ref in zip(filled, _eager_table_as_before_engines(model, frames), strict=True):
        torch.testing.assert_close(got, ref, rtol=0, atol=1e-3)  # float16 rounding apart, on another call
    again = FeatureTable(model, 64, disk_dir=str(tmp_path / "again"), progress=False, engine="eager")
    for got, ref in zip(again.table(frames), filled, strict=True):
        assert torch.equal(got, ref)  # eager is deterministic: a refill gives the same bits


def test_tables_filled_on_onnxruntime_are_within_tolerance_of_eager_and_keyed_apart(model, tmp_path):
    pytest.importorskip("onnxruntime")
    frames = _frames(tmp_path)
    store = tmp_path / "tables"
    on_engine = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="onnxruntime")
    filled = on_engine.table(frames)
    assert on_engine.engine.engine == "onnxruntime" and on_engine.table_engines == {"onnxruntime": 1}
    eager = _eager_table_as_before_engines(model, frames)
    for got, ref in zip(filled, eager, strict=True):
        assert got.dtype == torch.float16 and got.shape == ref.shape
        assert _rel(got, ref) <= engines.ENGINE_TOLERANCE
    (side,) = store.glob("*.json")
    meta = json.loads(side.read_text())
    assert meta["key"]["engine"] == "onnxruntime" and meta["engine"] == "onnxruntime"
    assert meta["engine_version"] == engines.version("onnxruntime")
    (f_im_side,) = (store / "f_im").glob("*.json")
    assert json.loads(f_im_side.read_text())["key"]["engine"] == "onnxruntime"
    # an eager run never reads an engine's table: it fills its own, bit for bit eager's
    exact = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="eager")
    exact_parts = exact.table(frames)
    assert exact.computed == 1 and exact.loaded == 0 and len(list(store.glob("*.json"))) == 2
    # a run on an engine reads a stored table of eager (first) or of any engine
    reader = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="onnxruntime")
    for got, ref in zip(reader.table(frames), exact_parts, strict=True):
        assert torch.equal(got, ref)
    assert reader.loaded == 1 and reader.computed == 0 and reader.table_engines == {"eager": 1}


def test_openvino_fills_tables_within_tolerance_of_eager(model, tmp_path):
    pytest.importorskip("openvino")
    pytest.importorskip("onnx")
    frames = _frames(tmp_path)
    table = FeatureTable(model, 64, progress=False, engine="openvino")  # in memory: no store
    filled = table.table(frames)
    assert table.engine.engine == "openvino"
    for got, ref in zip(filled, _eager_table_as_before_engines(model, frames), strict=True):
        assert _rel(got, ref) <= engines.ENGINE_TOLERANCE


def test_auto_fills_on_its_recorded_choice_and_reuses_the_record(auto, model, tmp_path, monkeypatch):
    pytest.importorskip("onnxruntime")
    monkeypatch.setattr(engines, "AUTO_ENGINES", ("onnxruntime",))
    frames = _frames(tmp_path)
    store = tmp_path / "tables"
    table = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="auto")
    filled = table.table(frames)
    selection = table.engine.selection
    assert selection is not None and selection.calibrated and selection.record.parent == store / "engines"
    record = json.loads(selection.record.read_text())
    assert record["engine"] == table.engine.engine in ("eager", "onnxruntime")
    assert record["key"]["fingerprint"] == frozen_fingerprint(model) and record["key"]["input_shape"][0] == 64
    meta = json.loads(next(store.glob("*.json")).read_text())
    assert meta["engine"] == record["engine"] and meta["engine_requested"] == "auto"
    for got, ref in zip(filled, _eager_table_as_before_engines(model, frames), strict=True):
        assert _rel(got, ref) <= engines.ENGINE_TOLERANCE

    def no_calibration(*args, **kwargs):
        raise AssertionError("calibrated again")

    monkeypatch.setattr(engines, "calibrate", no_calibration)
    other_scene = _frames(tmp_path / "other")
    again = FeatureTable(model, 64, disk_dir=str(store), progress=False, engine="auto")
    again.table(other_scene)  # a new table: filled on the recorded engine
    assert again.computed == 1 and again.engine.engine == record["engine"]
    assert again.engine.selection is not None and not again.engine.selection.calibrated


def test_rl_eval_computes_frames_on_the_checkpoints_engine(model):
    pytest.importorskip("onnxruntime")
    run = FrozenEngine("onnxruntime")
    rgb = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (1, 64, 64, 3), dtype=np.uint8))
    got = run.features(model, rgb)
    assert run.engine == "onnxruntime"
    with torch.inference_mode():
        ref = model.frozen_features(rgb)
    for g, r in zip(got, ref, strict=True):
        assert g.shape == r.shape and _rel(g, r) <= engines.ENGINE_TOLERANCE
    assert FrozenEngine("eager").features(model, rgb)[0].equal(ref[0])  # eager: the model's own forward


class _PoolToInput(torch.nn.Module):
    """Adaptive pooling to the input's own size, as the depth head's embedding does (a dynamic batch axis made
    this size a shape the ONNX exporter cannot fold)."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.conv = torch.nn.Conv2d(3, 8, 3, padding=1)

    def forward(self, x):
        up = torch.nn.functional.interpolate(self.conv(x), scale_factor=2, mode="nearest")
        return torch.nn.functional.adaptive_avg_pool2d(up, x.shape[-2:]), x.mean((1, 2, 3))


@pytest.mark.parametrize("name", ["onnxruntime", "openvino"])
def test_onnx_engines_run_any_batch_in_slices_of_the_built_one_and_export_per_frame_size(name):
    pytest.importorskip(name)
    pytest.importorskip("onnx")
    stack = _PoolToInput().eval().requires_grad_(False)
    call = engines.build(name, stack, torch.randn(4, 3, 8, 8), threads=1)
    assert isinstance(call, engines.FixedBatchCall) and call.batch == 4 and list(call.sessions) == [(4, 3, 8, 8)]
    x = torch.randn(11, 3, 8, 8)  # two full slices and one of 3 rows padded to 4
    for rows in (1, 4, 11):
        got = call(x[:rows])
        with torch.inference_mode():
            ref = stack(x[:rows])
        assert [tuple(g.shape) for g in got] == [tuple(r.shape) for r in ref]
        assert engines.relative_error(got, ref) < 1e-5, rows
    assert list(call.sessions) == [(4, 3, 8, 8)]  # one graph for every batch size
    wider = torch.randn(2, 3, 8, 12)
    with torch.inference_mode():
        assert engines.relative_error(call(wider), stack(wider)) < 1e-5
    assert list(call.sessions) == [(4, 3, 8, 8), (4, 3, 8, 12)]


def _tiny_model(*overrides: str):
    cfg = load_config(None, [*TINY, *overrides])
    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return build_model(cfg, probe_env(cfg.env), warn_random=False)


@pytest.fixture(scope="module")
def paper_model():
    """resnet18 + the paper's three heads (det, seg, dep: the depth head's embedding pools to f_im's size)."""
    return _tiny_model("heads.names=[det,seg,dep]")


@pytest.fixture(scope="module")
def a3c_model():
    """An f_im-only stack (A3C: the backbone alone is frozen)."""
    return _tiny_model("model.arch=a3c", "heads.names=[]", "rl.meta=false")


@pytest.mark.parametrize("name", ["onnxruntime", "openvino"])
@pytest.mark.parametrize("stack", ["paper_model", "a3c_model"])
def test_tables_of_three_heads_and_of_f_im_alone_fill_on_each_onnx_engine_within_tolerance(stack, name, tmp_path,
                                                                                             request):
    pytest.importorskip(name)
    pytest.importorskip("onnx")
    model = request.getfixturevalue(stack)
    assert model.frozen_is_f_im == (stack == "a3c_model")
    frames = _frames(tmp_path)  # 24 states: batches of 10, 10 and 4 (padded to 10)
    table = FeatureTable(model, 64, batch=10, progress=False, engine=name)
    filled = table.table(frames)
    assert table.engine.engine == name and table.table_engines == {name: 1}
    assert table.engine._calls["backbone"].batch == 10
    eager = _eager_table_as_before_engines(model, frames)
    assert len(filled) == len(eager)
    for got, ref in zip(filled, eager, strict=True):
        assert got.dtype == torch.float16 and got.shape == ref.shape and got.shape[0] == 24
        assert _rel(got, ref) <= engines.ENGINE_TOLERANCE


@pytest.mark.parametrize("stack", ["paper_model", "a3c_model"])
def test_auto_takes_an_onnx_engine_on_three_heads_and_on_f_im_alone(auto, stack, tmp_path, monkeypatch, request):
    """Every candidate builds on the stack (none is left out as unavailable), so auto's choice is a measured one."""
    pytest.importorskip("onnxruntime")
    model = request.getfixturevalue(stack)
    frames = _frames(tmp_path)
    table = FeatureTable(model, 64, batch=16, disk_dir=str(tmp_path / "tables"), progress=False, engine="auto")
    filled = table.table(frames)
    selection = table.engine.selection
    assert selection is not None and selection.calibrated
    candidates = [n for n in engines.AUTO_ENGINES if engines.installed(n)]
    assert sorted(selection.measured) == sorted(candidates)
    for name, measured in selection.measured.items():
        assert "unavailable" not in measured, (name, measured)
        assert measured["rel_error_vs_eager"] <= engines.ENGINE_TOLERANCE
    assert table.engine.engine == engines.pick(selection.measured)
    for got, ref in zip(filled, _eager_table_as_before_engines(model, frames), strict=True):
        assert _rel(got, ref) <= engines.ENGINE_TOLERANCE


@pytest.mark.parametrize("stack", ["paper_model", "a3c_model"])
def test_rl_eval_frames_on_an_onnx_engine_match_eager_at_any_batch(stack, request):
    pytest.importorskip("onnxruntime")
    model = request.getfixturevalue(stack)
    run = FrozenEngine("onnxruntime")
    rgb = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (3, 64, 64, 3), dtype=np.uint8))
    for rows in (2, 1, 3):  # built on the first call's batch of 2: one row padded, then two slices
        got = run.features(model, rgb[:rows])
        with torch.inference_mode():
            ref = model.frozen_features(rgb[:rows])
        assert run.engine == "onnxruntime" and len(got) == len(ref)
        for g, r in zip(got, ref, strict=True):
            assert g.shape == r.shape and _rel(g, r) <= engines.ENGINE_TOLERANCE
