"""The baselines' own policy architectures (``model.arch``), beside MVFM's :class:`mvfm.rl.model.PolicyCore`.

Every core takes PolicyCore's constructor arguments ``(in_channels, map_hw, num_actions, target_dim, **widths)``
and exposes the same parts (``input_gates``, ``cell``, ``heads_out``, an ``lstm`` :class:`LSTMCell`), so that the
A3C loss, rollout collection, feature caching and evaluation run every model unchanged. A core that reads frozen
outputs other than the head embeddings (RPLS and SP: f_im and the detector's score maps) declares them as
``inputs`` (see :class:`mvfm.rl.model.MVFMModel`); they are cached and tabled like any frozen output. ``core_class(arch)``
returns it; the models that use them are named in :mod:`mvfm.rl.presets`.
"""

from __future__ import annotations

import importlib

_CORES = {
    "mvfm": "mvfm.rl.model:PolicyCore",
    "a3c": "mvfm.rl.baselines.a3c:A3CCore",
    "rpls": "mvfm.rl.baselines.rpls:RPLSCore",
    "sp": "mvfm.rl.baselines.sp:SPCore",
    "tdrl": "mvfm.rl.baselines.tdrl:TDRLCore",
}


def core_class(arch: str):
    """The policy core class of ``model.arch`` (imported on demand)."""
    try:
        module, _, attr = _CORES[arch].partition(":")
    except KeyError:
        raise LookupError(f"model.arch {arch!r} has no policy core; choose from {', '.join(_CORES)}") from None
    return getattr(importlib.import_module(module), attr)
