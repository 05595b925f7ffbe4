"""Inference engines of the frozen perception stack, and the per-CPU choice of the fastest one within tolerance.

An engine runs a frozen fp32 module (one tensor in, one tensor or a tuple of tensors out) on the CPU:

- ``eager``: PyTorch itself (the reference every other engine is checked against);
- ``compile``: ``torch.compile`` (inductor);
- ``onnxruntime``: the module exported to ONNX (``torch.onnx.export``, TorchScript exporter, opset 17) at the
  shape of the batch it is built on and run by ONNX Runtime's CPU provider (``pip install 'mvfm[onnx]'``);
- ``openvino``: the same ONNX export read by OpenVINO and compiled for its CPU plugin with fp32 inference precision
  (OpenVINO would otherwise run bf16 on CPUs with AMX) (``pip install 'mvfm[openvino]'``).

:func:`build` makes a call of the module on one engine; ``mvfm bench heads --engines`` times them side by side.
The ONNX engines run one static input shape per exported graph (a dynamic batch axis leaves shapes the exporter
cannot fold, e.g. the output size of the depth head's adaptive pooling, which is f_im's own): a call of another
batch size runs in slices of the built batch, the last one padded with copies of its last row and the padding's
outputs dropped (rows of a frozen stack in eval mode do not interact); a call of another frame size exports a graph
for that shape too (:class:`FixedBatchCall`).
:func:`select` is what the feature-table fill and ``rl eval`` use (``model.frozen_engine``): ``eager`` runs
PyTorch; a named engine is built and checked against eager on the first batch (its relative L2 error at most
:data:`ENGINE_TOLERANCE`, else a one-line error); ``auto`` calibrates on first use: it times eager and each
installed engine of :data:`AUTO_ENGINES` on the first batch (interleaved, :func:`interleaved_ms`), keeps those
within tolerance, picks the one with the largest speed-up over eager (:func:`pick`; eager where none is faster)
and records the choice in a JSON file (:func:`choice_record_path`), keyed by the stack's fingerprint, the input
shape, the threads, the CPU model, torch's CPU capability and the versions of torch and of the candidate engines.
A later run with the same key reads the record instead of calibrating; a record that cannot be read is ignored
with a one-line warning and the stack is calibrated again. A missing optional package only removes its engine
from the candidates: with none installed, ``auto`` is eager without calibrating. ``compile`` is never a
candidate of ``auto``: its build (inductor's C++ compilation) is repeated in every process and needs a compiler
toolchain; name it to use it. Environment variable ``MVFM_FROZEN_ENGINE`` (an engine name) sets what ``auto``
means in this process (the test suite sets ``eager``, so that its tables stay bit-identical run to run).

Engines other than eager are used for fp32 stacks on the CPU only: a bf16 stack or one on another device runs
eager.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import json
import os
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # torch is imported where it is used: `mvfm --help` (the bench's options) must not import it
    from torch import Tensor, nn

ENGINES = ("eager", "compile", "onnxruntime", "openvino")
"""Every engine :func:`build` knows."""
AUTO_ENGINES = ("onnxruntime", "openvino")
"""The engines ``auto`` calibrates against eager (where installed)."""
CHOICES = ("auto", *ENGINES)
"""Values of ``model.frozen_engine``."""
ENGINE_TOLERANCE = 1e-3
"""Largest relative L2 error of an engine's output against eager PyTorch's for it to count as equal (each output
of a module with several: the largest)."""
EXTRAS = {"onnxruntime": "onnx", "openvino": "openvino"}
"""The ``mvfm`` extra that installs each optional engine."""
PACKAGES = {"onnxruntime": ("onnxruntime", "onnx"), "openvino": ("openvino", "onnx")}
"""The Python packages each optional engine imports."""
ENGINE_ENV = "MVFM_FROZEN_ENGINE"
"""Environment variable: the engine ``auto`` stands for in this process."""
RECORD_FORMAT = "mvfm.engine_choice"
RECORD_VERSION = 1


class EngineUnavailable(RuntimeError):
    """A named engine whose package is not installed (the message names the extra to install)."""


def installed(name: str) -> bool:
    """Whether engine ``name``'s packages are importable (eager and compile always are)."""
    return all(importlib.util.find_spec(p) is not None for p in PACKAGES.get(name, ()))


def install_hint(name: str) -> str:
    return f"pip install 'mvfm[{EXTRAS[name]}]'" if name in EXTRAS else "it ships with torch"


def version(name: str) -> str:
    """The version of the package behind engine ``name`` (torch's for eager and compile)."""
    module = PACKAGES.get(name, ("torch",))[0]
    try:
        return str(importlib.import_module(module).__version__)
    except Exception:  # not installed, or no __version__
        return "unknown"


def _as_tuple(out: Tensor | Sequence[Tensor]) -> tuple[Tensor, ...]:
    import torch

    return (out,) if isinstance(out, torch.Tensor) else tuple(out)


def relative_error(out: Sequence[Tensor], reference: Sequence[Tensor]) -> float:
    """The largest relative L2 error of ``out``'s tensors against ``reference``'s (compared in float32)."""
    if len(out) != len(reference):
        return float("inf")
    errors = [0.0]
    for o, r in zip(out, reference):
        if o.shape != r.shape:
            return float("inf")
        r = r.float()
        errors.append(float((o.float() - r).norm() / r.norm().clamp_min(1e-12)))
    return max(errors)


def _export_onnx(module: nn.Module, example: Tensor, path: str) -> list[str]:
    """``module`` exported to ONNX at ``path`` at ``example``'s shape (static); returns the output names."""
    import torch

    with torch.inference_mode():
        n_out = len(_as_tuple(module(example)))
    outputs = [f"output{i}" for i in range(n_out)]
    with warnings.catch_warnings(), torch.inference_mode():
        warnings.simplefilter("ignore")  # the exporter's deprecation and tracer notes
        torch.onnx.export(module, (example,), path, dynamo=False, opset_version=17, input_names=["input"],
                          output_names=outputs)
    return outputs


def _onnx_session(name: str, module: nn.Module, example: Tensor, threads: int
                  ) -> Callable[[Tensor], tuple[Tensor, ...]]:
    """``module`` exported at ``example``'s shape and compiled by engine ``name`` (onnxruntime or openvino): a call
    of inputs of exactly that shape."""
    import torch

    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "stack.onnx")
        _export_onnx(module, example, path)
        if name == "onnxruntime":
            import onnxruntime

            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads, options.inter_op_num_threads = threads, 1
            session = onnxruntime.InferenceSession(path, options, providers=["CPUExecutionProvider"])

            def run_onnxruntime(x: Tensor) -> tuple[Tensor, ...]:
                return tuple(torch.from_numpy(o) for o in session.run(None, {"input": x.numpy()}))

            return run_onnxruntime
        import openvino

        core = openvino.Core()
        compiled_model = core.compile_model(core.read_model(path), "CPU", {
            "INFERENCE_NUM_THREADS": threads, "INFERENCE_PRECISION_HINT": "f32"})

        def run_openvino(x: Tensor) -> tuple[Tensor, ...]:
            result = compiled_model(x.numpy(), share_outputs=False)
            return tuple(torch.from_numpy(result[o]) for o in compiled_model.outputs)

        return run_openvino


class FixedBatchCall:
    """A module on an ONNX engine (onnxruntime or openvino), one static-shape graph per input shape: inputs of any
    batch size run in slices of ``batch`` rows (the last padded with copies of its last row, whose outputs are
    dropped); a graph is exported and compiled on the first input of each frame shape."""

    def __init__(self, name: str, module: nn.Module, example: Tensor, threads: int) -> None:
        self.name, self.module, self.threads = name, module, threads
        self.batch = int(example.shape[0])
        """The batch of every graph (that of the example it was built on)."""
        if self.batch < 1:
            raise ValueError(f"engine {name}: cannot build on an empty batch")
        self.sessions: dict[tuple[int, ...], Callable[[Tensor], tuple[Tensor, ...]]] = {}
        """The compiled graph of each input shape (batch included)."""
        self._session(self._input(example[: self.batch]))

    def _input(self, x: Tensor) -> Tensor:
        return x.detach().float().contiguous()

    def _session(self, x: Tensor) -> Callable[[Tensor], tuple[Tensor, ...]]:
        shape = tuple(int(s) for s in x.shape)
        if shape not in self.sessions:
            self.sessions[shape] = _onnx_session(self.name, self.module, x, self.threads)
        return self.sessions[shape]

    def __call__(self, x: Tensor) -> tuple[Tensor, ...]:
        import torch

        x, rows = self._input(x), int(x.shape[0])
        if rows == 0:
            raise ValueError(f"engine {self.name}: an empty batch")
        parts: list[tuple[Tensor, ...]] = []
        for start in range(0, rows, self.batch):
            chunk = x[start:start + self.batch]
            n = int(chunk.shape[0])
            if n < self.batch:
                chunk = torch.cat([chunk, chunk[-1:].expand(self.batch - n, *chunk.shape[1:])]).contiguous()
            out = self._session(chunk)(chunk)
            if any(o.shape[0] != self.batch for o in out):
                raise ValueError(f"engine {self.name}: an output of the stack is not batched along its first axis "
                                 f"({[tuple(o.shape) for o in out]} for a batch of {self.batch})")
            parts.append(tuple(o[:n] for o in out))
        if len(parts) == 1:
            return parts[0]
        return tuple(torch.cat(outputs) for outputs in zip(*parts))


def build(name: str, module: nn.Module, example: Tensor, threads: int) -> Callable[[Tensor], tuple[Tensor, ...]]:
    """A call of the frozen fp32 ``module`` on engine ``name``, built (exported, compiled) on ``example``: it takes
    a batch of any size shaped like ``example`` otherwise and returns float32 CPU tensors (the ONNX engines:
    :class:`FixedBatchCall`, a graph at ``example``'s batch). Raises :class:`EngineUnavailable` when the engine's
    package is not installed."""
    import torch

    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r}; valid: {', '.join(ENGINES)}")
    if not installed(name):
        raise EngineUnavailable(f"engine {name} is not installed: {install_hint(name)}")
    module = module.eval()
    if name == "eager":
        return lambda x: _as_tuple(module(x))
    if name == "compile":
        compiled = torch.compile(module)
        with torch.inference_mode():
            compiled(example)  # compiles
        return lambda x: _as_tuple(compiled(x))
    return FixedBatchCall(name, module, example, threads)


def interleaved_ms(eager: Callable[[], Any], other: Callable[[], Any], repeats: int, warmup: int
                   ) -> tuple[list[float], list[float]]:
    """Times in ms of ``eager`` and ``other``, one call of each in turn, so that both meet the same load of a
    shared machine and their ratio is one of like with like."""
    for _ in range(warmup):
        eager(), other()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for fn, out in ((eager, times[0]), (other, times[1])):
            start = time.perf_counter()
            fn()
            out.append((time.perf_counter() - start) * 1e3)
    return times


def pick(measured: dict[str, dict[str, Any]], candidates: Sequence[str] | None = None) -> str:
    """The engine with the largest ``speedup_vs_eager`` among those of ``measured`` (name -> a dict with
    ``speedup_vs_eager`` and ``rel_error_vs_eager``) within :data:`ENGINE_TOLERANCE` (and in ``candidates`` where
    given); eager, whose speed-up is 1, where none is faster."""
    best, best_speedup = "eager", 1.0
    for name, m in measured.items():
        if candidates is not None and name not in candidates:
            continue
        speedup, error = m.get("speedup_vs_eager"), m.get("rel_error_vs_eager")
        if speedup is None or error is None or error > ENGINE_TOLERANCE:
            continue
        if speedup > best_speedup:
            best, best_speedup = name, float(speedup)
    return best


def cpu_identity() -> dict[str, str]:
    """The CPU model and torch's CPU capability (what an engine's speed depends on besides the stack)."""
    from mvfm.perception.inference import cpu_capability, cpu_model_name

    return {"cpu": cpu_model_name(), "cpu_capability": cpu_capability()}


def default_record_dir() -> Path:
    """Where choices are recorded without a feature-table folder: ``$XDG_CACHE_HOME/mvfm/engines``."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mvfm" / "engines"


def choice_key(fingerprint: str, shape: Sequence[int], threads: int, candidates: Sequence[str]) -> dict[str, Any]:
    """What a recorded choice is valid for."""
    import torch

    return {"fingerprint": fingerprint, "input_shape": [int(s) for s in shape], "threads": int(threads),
            **cpu_identity(), "torch": torch.__version__,
            "candidates": {name: version(name) for name in candidates}}


def choice_record_path(folder: str | Path, key: dict[str, Any]) -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]
    return Path(folder) / f"choice-{digest}.json"


def read_choice(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The recorded choice at ``path`` for ``key`` (plain JSON), or None: none yet, or unreadable (one warning)."""
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT \
                or record.get("version") != RECORD_VERSION:
            raise ValueError(f"not a {RECORD_FORMAT} version {RECORD_VERSION} record")
        if record.get("key") != key:
            raise ValueError("its key is not the one its file name says")
        if record.get("engine") not in ENGINES:
            raise ValueError(f"unknown engine {record.get('engine')!r}")
        return record
    except (OSError, ValueError, TypeError) as exc:
        warnings.warn(f"engine choice record {path} is unreadable ({exc}); calibrating again", stacklevel=3)
        return None


@dataclass
class Selection:
    """The engine a frozen stack runs on, and how it was chosen."""

    engine: str
    call: Callable[[Tensor], tuple[Tensor, ...]]
    """The module on that engine."""
    requested: str
    """``auto`` or the engine asked for."""
    calibrated: bool = False
    """Whether this selection timed the engines (False: a named engine, eager, or a recorded choice)."""
    record: Path | None = None
    """The JSON file the choice is recorded in (auto only)."""
    measured: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Per engine: speed-up over eager, error against eager, build time, or why it was not measured."""


def resolve_request(requested: str) -> str:
    """``requested`` with ``auto`` replaced by :data:`ENGINE_ENV` where it is set."""
    if requested not in CHOICES:
        raise ValueError(f"unknown frozen engine {requested!r}; valid: {', '.join(CHOICES)}")
    if requested == "auto":
        forced = os.environ.get(ENGINE_ENV, "").strip()
        if forced:
            if forced not in CHOICES:
                raise ValueError(f"{ENGINE_ENV}={forced!r} is not an engine; valid: {', '.join(CHOICES)}")
            return forced
    return requested


def select(requested: str, module: nn.Module, example: Tensor, fingerprint: str, threads: int,
           record_dir: str | Path | None = None, repeats: int = 3, warmup: int = 1) -> Selection:
    """The engine ``module`` runs on for ``requested`` (``auto`` or an engine name; see the module docstring).

    ``example`` is a batch of real inputs (the first batch of a fill); ``fingerprint`` names the module's frozen
    weights; ``threads`` the intra-op threads it runs with; ``record_dir`` the folder of recorded choices
    (default :func:`default_record_dir`). Raises :class:`EngineUnavailable` for a named engine that is not
    installed and ``ValueError`` for one whose error against eager exceeds :data:`ENGINE_TOLERANCE`."""
    import torch

    requested = resolve_request(requested)
    module = module.eval()
    eager = build("eager", module, example, threads)
    if requested == "eager":
        return Selection("eager", eager, requested)
    if requested != "auto":
        call = build(requested, module, example, threads)
        with torch.inference_mode():
            error = relative_error(call(example), eager(example))
        if error > ENGINE_TOLERANCE:
            raise ValueError(f"frozen engine {requested}: its output differs from eager's by {error:.1e} (relative "
                             f"L2) on this stack, over the tolerance {ENGINE_TOLERANCE:.0e}; use auto or eager")
        return Selection(requested, call, requested, measured={requested: {"rel_error_vs_eager": error}})
    candidates = [name for name in AUTO_ENGINES if installed(name)]
    if not candidates:
        return Selection("eager", eager, requested)
    key = choice_key(fingerprint, example.shape, threads, candidates)
    path = choice_record_path(record_dir if record_dir is not None else default_record_dir(), key)
    record = read_choice(path, key)
    if record is not None:
        name = record["engine"]
        if name == "eager":
            return Selection("eager", eager, requested, record=path, measured=record.get("measured", {}))
        try:
            return Selection(name, build(name, module, example, threads), requested, record=path,
                             measured=record.get("measured", {}))
        except Exception as exc:  # it built when calibrated: fall back rather than stop a fill
            warnings.warn(f"frozen engine {name} (recorded in {path}) failed to build ({type(exc).__name__}: "
                          f"{exc}); using eager", stacklevel=2)
            return Selection("eager", eager, requested, record=path)
    measured = calibrate(module, example, eager, candidates, threads, repeats, warmup)
    name = pick(measured)
    calls = {n: m.pop("_call") for n, m in measured.items() if "_call" in m}
    _write_record(path, {"format": RECORD_FORMAT, "version": RECORD_VERSION, "key": key, "engine": name,
                         "tolerance": ENGINE_TOLERANCE, "measured": measured,
                         "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    return Selection(name, calls.get(name, eager), requested, calibrated=True, record=path, measured=measured)


def calibrate(module: nn.Module, example: Tensor, eager: Callable[[Tensor], tuple[Tensor, ...]],
              candidates: Sequence[str], threads: int, repeats: int = 3, warmup: int = 1
              ) -> dict[str, dict[str, Any]]:
    """Per candidate: its build time, error against eager and speed-up over eager on ``example`` (timed
    interleaved with eager), or the reason it could not be built; the built call is under ``_call``."""
    import torch

    with torch.inference_mode():
        reference = eager(example)
    measured: dict[str, dict[str, Any]] = {}
    for name in candidates:
        start = time.perf_counter()
        try:
            call = build(name, module, example, threads)
        except Exception as exc:  # an engine that cannot take this stack is left out, not fatal
            measured[name] = {"unavailable": f"{type(exc).__name__}: {exc}"[:300]}
            continue
        build_s = time.perf_counter() - start
        with torch.inference_mode():
            error = relative_error(call(example), reference)
            eager_ms, engine_ms = interleaved_ms(partial(eager, example), partial(call, example), repeats, warmup)
        measured[name] = {"version": version(name), "build_s": build_s, "rel_error_vs_eager": error,
                          "eager_median_ms": statistics.median(eager_ms), "median_ms": statistics.median(engine_ms),
                          "speedup_vs_eager": statistics.median(eager_ms) / statistics.median(engine_ms),
                          "_call": call}
    return measured


def _write_record(path: Path, record: dict[str, Any]) -> None:
    from mvfm.files import atomic_write_json

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, record, indent=1, sort_keys=True)
    except OSError as exc:
        warnings.warn(f"cannot record the frozen engine choice in {path} ({exc}); it is calibrated again next time",
                      stacklevel=3)


__all__ = ["AUTO_ENGINES", "CHOICES", "ENGINES", "ENGINE_ENV", "ENGINE_TOLERANCE", "EXTRAS", "EngineUnavailable",
           "FixedBatchCall", "Selection", "build", "calibrate", "choice_key", "choice_record_path",
           "default_record_dir", "installed", "interleaved_ms", "pick", "read_choice", "relative_error",
           "resolve_request", "select", "version"]
