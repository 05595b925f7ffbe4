"""The MVFM navigation policy (paper Algorithm 1) as a plain ``nn.Module``.

``f_im = M_ext(I_t)`` (frozen backbone) -> each selected head's embedding (only its policy parameters train)
-> ``Concat`` -> pointwise fusion conv -> [fused map, tiled target word embedding, tiled previous action]
(SAVN) -> pointwise conv -> flatten -> linear -> LSTM (hidden 512) -> policy logits and a scalar value.

The frozen part (backbone and the frozen trunk of every head) is split off with ``torch.fx``
(:class:`mvfm.perception.head_split.HeadSplit`) so that its output can be cached per simulator state; ``policy``
then only runs trainable layers. The recurrent part is written with its own layers (:class:`Linear`,
:class:`PointwiseConv`, :class:`LSTMCell`) that accept either shared weights ``(out, in)`` or one weight per
batch row ``(B, out, in)``: meta-SGD adapts a copy of the parameters per environment and swaps them in with
``torch.func.functional_call``. The LSTM cell is plain matmuls and sigmoid/tanh because torch's fused cell has
no double backward (second-order meta-gradients need one).
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvfm.perception.head_split import HeadSplit

if TYPE_CHECKING:
    from mvfm.perception.backbone import Backbone
    from mvfm.perception.ground_truth import GroundTruthBackbone
    from mvfm.perception.head import Head
    from mvfm.rl.build import EnvInfo
    from mvfm.rl.config import ModelConfig

ADAPTABLE_MODULES: tuple[str, ...] = (
    "fusion", "target_embed", "action_embed", "joint", "lstm_input", "lstm", "actor", "critic",
)
"""Modules of :class:`PolicyCore` that meta-SGD may adapt (``rl.meta_adapt``)."""

FRAME_INPUTS: tuple[str, ...] = ("f_im", "det_scores")
"""Frozen inputs of the frame a baseline core may declare (``inputs``): the backbone map f_im and the det head's
per-class score maps (:func:`mvfm.rl.baselines.detection.det_score_maps`). Both are functions of the frame alone,
so they are cached per state and filled into the feature tables like the head trunks' outputs."""
EPISODE_INPUTS: tuple[str, ...] = ("target_f_im", "scene_index")
"""Inputs fixed for an episode (after the frame inputs, in a core's ``inputs``): ``target_f_im``, f_im of the
episode's target image (TDRL; looked up in the same feature table / cache as the frames, by the env's
``target_frame_index`` / ``target_state_key``, else computed from the ``target_rgb`` observation), and
``scene_index``, the core's index of the episode's scene (``core.scene_index(scene_id)``) as a one-channel map."""
FROZEN_INPUTS: tuple[str, ...] = FRAME_INPUTS + EPISODE_INPUTS


def batched_linear(x: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
    """``x (B, ..., in)`` times a shared ``(out, in)`` or per-row ``(B, out, in)`` weight."""
    if weight.dim() == 2:
        return F.linear(x, weight, bias)
    b = weight.shape[0]
    y = torch.bmm(x.reshape(b, -1, x.shape[-1]), weight.transpose(1, 2))
    if bias is not None:
        y = y + (bias if bias.dim() == 1 else bias.unsqueeze(1))
    return y.reshape(*x.shape[:-1], weight.shape[1])


class Linear(nn.Module):
    """A linear layer whose weight may be batched (one per batch row), initialised like ``nn.Linear``."""

    def __init__(self, in_features: int, out_features: int, bias: bool = True) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(out_features, in_features))
        self.bias = nn.Parameter(torch.empty(out_features)) if bias else None
        nn.init.kaiming_uniform_(self.weight, a=math.sqrt(5))
        if self.bias is not None:
            bound = 1 / math.sqrt(in_features) if in_features > 0 else 0
            nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: Tensor) -> Tensor:
        return batched_linear(x, self.weight, self.bias)


class PointwiseConv(Linear):
    """A 1x1 convolution over ``(B, C, h, w)`` maps (a linear layer over channels), batchable weights."""

    def forward(self, x: Tensor) -> Tensor:
        if self.weight.dim() == 2:
            return F.conv2d(x, self.weight[:, :, None, None], self.bias)
        return batched_linear(x.permute(0, 2, 3, 1), self.weight, self.bias).permute(0, 3, 1, 2)


class LSTMCell(nn.Module):
    """An LSTM cell from matmuls and sigmoid/tanh (double-differentiable, batchable weights)."""

    def __init__(self, input_size: int, hidden_size: int) -> None:
        super().__init__()
        self.hidden_size = hidden_size
        bound = 1 / math.sqrt(hidden_size)
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size).uniform_(-bound, bound))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(4 * hidden_size).uniform_(-bound, bound))

    def forward(self, x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        return self.step(batched_linear(x, self.weight_ih, self.bias), h, c)

    def step(self, gates_x: Tensor, h: Tensor, c: Tensor, weight_hh_t: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """The recurrence given the input part of the gates (precomputed for a whole sequence at once);
        ``weight_hh_t``: ``weight_hh`` transposed and contiguous, hoisted out of a loop over steps by
        :meth:`sequence` (the per-step weight gradients then accumulate in one layout)."""
        if weight_hh_t is not None:
            return _step(gates_x, h, c, weight_hh_t)
        return _activate(gates_x + batched_linear(h, self.weight_hh, None), c)

    def sequence(self, gates_x: Tensor, h: Tensor, c: Tensor, keep: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """S steps of the recurrence: gates_x (B, S, 4H), keep (S, B, 1) (0 resets the state after that step) ->
        hidden states (B, S, H) before the resets, and the final h, c. With a shared weight and a graph being
        built, :class:`_SharedWeightSequence` runs the steps (same values, a cheaper backward)."""
        wt = self.weight_hh.t().contiguous() if self.weight_hh.dim() == 2 else None
        if (wt is not None and torch.is_grad_enabled() and not getattr(_AUTOGRAD_LSTM, "on", False)
                and any(t.requires_grad for t in (gates_x, h, c, wt))):
            return _SharedWeightSequence.apply(gates_x, h, c, wt, keep)
        return recur(lambda g, h, c: self.step(g, h, c, wt), gates_x, h, c, keep)


_AUTOGRAD_LSTM = threading.local()


@contextlib.contextmanager
def autograd_lstm_backward() -> Iterator[None]:
    """Within (this thread): :meth:`LSTMCell.sequence` leaves its steps to autograd instead of
    :class:`_SharedWeightSequence`. For graphs whose backward builds a graph itself (meta-SGD's second-order inner
    steps): autograd then computes only the gradients that backward asks for, where the written-out one would
    recompute the steps and every input's gradient."""
    before = getattr(_AUTOGRAD_LSTM, "on", False)
    _AUTOGRAD_LSTM.on = True
    try:
        yield
    finally:
        _AUTOGRAD_LSTM.on = before


class _SharedWeightSequence(torch.autograd.Function):
    """S steps of :meth:`LSTMCell.step` with one shared recurrent weight, with a backward written out.

    The forward runs the same operations as :meth:`LSTMCell.step` (:func:`_gates`, so the same values).
    Autograd's backward of that loop computes the recurrent weight's gradient once per step, an outer product of a
    (B, H) and a (B, 4H) matrix, and adds each into the (H, 4H) gradient: with B = 10 envs that is most of
    meta-SGD's learner time, bound by writing (H, 4H) matrices. The written-out backward stacks the steps and computes it
    as one matrix product over all S x B rows. A backward that itself builds a graph (``create_graph``: the
    second-order term of meta-SGD's inner step) recomputes the steps with autograd and differentiates them, so
    that higher derivatives are autograd's own.
    """

    @staticmethod
    def forward(ctx, gates_x: Tensor, h: Tensor, c: Tensor, wt: Tensor, keep: Tensor):  # type: ignore[override]
        ctx.save_for_backward(gates_x, h, c, wt, keep)
        steps = []  # per step: h and c coming in, and the gate activations (_gates)
        hs = []
        for s in range(gates_x.shape[1]):
            si, sf, tg, so, c_new, tc = _gates(torch.addmm(gates_x[:, s], h, wt), c)
            h_new = so * tc
            steps.append((h, c, si, sf, tg, so, tc))
            hs.append(h_new)
            h, c = h_new * keep[s], c_new * keep[s]
        ctx.steps = steps
        return torch.stack(hs, 1), h, c

    @staticmethod
    def backward(ctx, d_hs: Tensor, d_h: Tensor, d_c: Tensor):  # type: ignore[override]
        gates_x, h0, c0, wt, keep = ctx.saved_tensors
        wanted = ctx.needs_input_grad[:4]
        if torch.is_grad_enabled():  # create_graph: autograd differentiates the recomputed steps
            inputs = [t for t, w in zip((gates_x, h0, c0, wt), wanted) if w]
            outputs = recur(lambda g, h, c: _step(g, h, c, wt), gates_x, h0, c0, keep)
            grads = iter(torch.autograd.grad(outputs, inputs, (d_hs, d_h, d_c), create_graph=True,
                                             allow_unused=True))
            return (*(next(grads) if w else None for w in wanted), None)
        S = gates_x.shape[1]
        dgates = gates_x.new_empty(S, *gates_x.shape[:1], gates_x.shape[2])
        dh_next, dc_next = d_h, d_c  # gradients of the state leaving step s (after its reset)
        for s in range(S - 1, -1, -1):
            _, c_prev, si, sf, tg, so, tc = ctx.steps[s]
            dh = d_hs[:, s] + dh_next * keep[s]
            dc = dc_next * keep[s] + dh * so * (1 - tc * tc)
            torch.cat([dc * tg * si * (1 - si), dc * c_prev * sf * (1 - sf), dc * si * (1 - tg * tg),
                       dh * tc * so * (1 - so)], dim=-1, out=dgates[s])
            dh_next = dgates[s] @ wt.t()
            dc_next = dc * sf
        d_wt = None
        if wanted[3]:
            h_in = torch.stack([step[0] for step in ctx.steps])  # (S, B, H): the h each step read
            d_wt = h_in.reshape(-1, h_in.shape[-1]).t() @ dgates.reshape(-1, dgates.shape[-1])
        return (dgates.transpose(0, 1) if wanted[0] else None, dh_next if wanted[1] else None,
                dc_next if wanted[2] else None, d_wt, None)


def _step(gates_x: Tensor, h: Tensor, c: Tensor, wt: Tensor) -> tuple[Tensor, Tensor]:
    """One LSTM step with the shared recurrent weight transposed, ``wt`` (H, 4H)."""
    return _activate(torch.addmm(gates_x, h, wt), c)


def _gates(gates: Tensor, c: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The LSTM's gate activations from its pre-activations (i, f, g, o) and the cell state coming in: sigmoid(i),
    sigmoid(f), tanh(g), sigmoid(o), the new cell state and its tanh (what the written-out backward reuses)."""
    i, f, g, o = gates.chunk(4, dim=-1)
    si, sf, tg, so = torch.sigmoid(i), torch.sigmoid(f), torch.tanh(g), torch.sigmoid(o)
    c_new = sf * c + si * tg
    return si, sf, tg, so, c_new, torch.tanh(c_new)


def _activate(gates: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
    """The LSTM's new h and c from its gate pre-activations (i, f, g, o) and the cell state coming in."""
    _, _, _, so, c, tc = _gates(gates, c)
    return so * tc, c


def recur(cell: Callable[[Tensor, Tensor, Tensor], tuple[Tensor, Tensor]], gates_x: Tensor, h: Tensor, c: Tensor,
          keep: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``cell(gates_x[:, s], h, c)`` for each of the S steps of gates_x (B, S, G), the state reset after the steps
    where ``keep`` (S, B, 1) is 0 -> hidden states (B, S, H) before the resets, and the final h, c."""
    hs = []
    for s in range(gates_x.shape[1]):
        h, c = cell(gates_x[:, s], h, c)
        hs.append(h)
        h, c = h * keep[s], c * keep[s]
    return torch.stack(hs, 1), h, c


def actor_critic(input_size: int, hidden_size: int, num_actions: int) -> tuple[LSTMCell, Linear, Linear]:
    """The LSTM, actor and critic of an A3C policy, the actor initialised near-uniform (A3C's normalised-column
    init, scale 0.01) and both output biases zero."""
    lstm, actor, critic = LSTMCell(input_size, hidden_size), Linear(hidden_size, num_actions), Linear(hidden_size, 1)
    assert actor.bias is not None and critic.bias is not None  # built with bias=True above
    with torch.no_grad():
        actor.weight.mul_(0.01 / actor.weight.norm(dim=1, keepdim=True).clamp_min(1e-8))
        actor.bias.zero_()
        critic.bias.zero_()
    return lstm, actor, critic


@dataclass(frozen=True)
class Widths:
    """The ``model.*`` widths every policy core is given, with their defaults; a core reads the ones its
    architecture has (``Core.widths``)."""

    fused_channels: int = 64
    target_channels: int = 64
    action_channels: int = 10
    joint_channels: int = 64
    lstm_input_size: int = 512
    hidden_size: int = 512


@dataclass(frozen=True)
class CoreContext:
    """What a core's :meth:`Core.build_options` may read to compute its own constructor options."""

    model: ModelConfig
    """The run's ``model.*`` config."""
    env: EnvInfo
    """The env the policy is built for (class names, target, entry point)."""
    heads: dict[str, Head]
    """The perception heads of the policy, by name."""
    target_table: Tensor | None
    """(num_classes, D) word vectors of the target classes; None without a target embedding."""
    stored: dict[str, Any] | None = None
    """What the core stored in a checkpoint (:meth:`Core.stored_options`), when the model is rebuilt from one."""


class Core(nn.Module):
    """Base class of every policy core (``model.arch``): the trainable recurrent part of the policy.

    The constructor of every core is ``(in_channels, map_hw, num_actions, target_dim, **widths)``, ``widths`` the
    fields of :class:`Widths` (read back as ``self.widths``); a core that declares ``inputs`` is also given
    ``input_channels``, and a core whose :meth:`build_options` returns options gets those keywords too.

    The parts, each callable through ``forward(..., part=NAME)`` so that ``torch.func.functional_call`` runs any of
    them at swapped-in parameters (meta-SGD): ``input_gates(joint_map, target_vec, prev_action)`` (the one a core
    must define: everything before the recurrence, the LSTM's input contribution ``W_ih x + b``), ``cell`` and
    ``cells`` (one and S recurrent steps of ``self.lstm``, an :class:`LSTMCell`), ``heads_out`` (``self.actor``
    and ``self.critic``) and ``step`` (all of them). Every core sets ``hidden_size`` and ``num_actions``.

    A core that reads frozen outputs other than the head embeddings declares them as ``inputs``
    (:data:`FROZEN_INPUTS`, see :class:`MVFMModel`). Cores are registered in ``mvfm.rl.cores.CORES``; a
    third-party core through the ``mvfm.cores`` entry-point group.
    """

    inputs: ClassVar[tuple[str, ...]] = ()
    """Frozen inputs the core reads in place of the head embeddings (empty: the embeddings)."""
    hidden_size: int
    num_actions: int
    lstm: LSTMCell
    actor: Linear
    critic: Linear

    def __init__(self, in_channels: int, map_hw: tuple[int, int], num_actions: int, target_dim: int,
                 **widths: int) -> None:
        super().__init__()
        del in_channels, target_dim  # a subclass builds its layers from them
        self.map_hw = tuple(map_hw)
        self.num_actions = num_actions
        self.widths = Widths(**widths)
        self.hidden_size = self.widths.hidden_size

    @classmethod
    def build_options(cls, context: CoreContext) -> dict[str, Any]:
        """Constructor keywords of this core beyond the shared ones, computed from the run (default: none)."""
        del context
        return {}

    def stored_options(self) -> dict[str, Any] | None:
        """What a checkpoint keeps so that :meth:`build_options` rebuilds this core without files (default: None)."""
        return None

    def forward(self, *args: Tensor | None, part: str = "step"):
        """``part="step"`` (default): one whole step, see :meth:`step`; else one of ``input_gates``, ``cell``,
        ``cells``, ``heads_out`` or a core's own part."""
        return getattr(self, part)(*args)

    def step(
        self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor, h: Tensor, c: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(B, C, h, w) map, (B, D) target vectors, (B, A) one-hot previous action, LSTM state ->
        (logits (B, A), value (B,), h, c)."""
        h, c = self.cell(self.input_gates(joint_map, target_vec, prev_action), h, c)
        logits, value = self.heads_out(h)
        return logits, value, h, c

    def input_gates(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        """Everything before the recurrence: the LSTM's input contribution ``W_ih x + b`` (N, 4H).

        With per-env (batched) weights the N rows must be env-major (all steps of env 0, then env 1, ...).
        """
        raise NotImplementedError(f"{type(self).__name__} must define input_gates")

    def cell(self, gates_x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        """One recurrent step from precomputed input gates."""
        return self.lstm.step(gates_x, h, c)

    def cells(self, gates_x: Tensor, h: Tensor, c: Tensor, keep: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """S steps of :meth:`cell`: gates_x (B, S, G), keep (S, B, 1) (0 resets the state after that step) ->
        hidden states (B, S, H) before the resets, and the final h, c (:meth:`LSTMCell.sequence`)."""
        if type(self).cell is Core.cell:
            return self.lstm.sequence(gates_x, h, c, keep)
        return recur(self.cell, gates_x, h, c, keep)

    def heads_out(self, h: Tensor) -> tuple[Tensor, Tensor]:
        """Hidden states (..., H) -> policy logits and value."""
        return self.actor(h), self.critic(h).squeeze(-1)


class PolicyCore(Core):
    """Fusion conv -> SAVN target/action tiling -> pointwise conv -> linear -> LSTM -> policy and value."""

    def __init__(self, in_channels: int, map_hw: tuple[int, int], num_actions: int, target_dim: int,
                 **widths: int) -> None:
        super().__init__(in_channels, map_hw, num_actions, target_dim, **widths)
        w = self.widths
        self.fusion = PointwiseConv(in_channels, w.fused_channels)
        self.target_embed = Linear(target_dim, w.target_channels) if target_dim > 0 else None
        self.action_embed = Linear(num_actions, w.action_channels)
        joint_in = w.fused_channels + (w.target_channels if target_dim > 0 else 0) + w.action_channels
        self.joint = PointwiseConv(joint_in, w.joint_channels)
        self.lstm_input = Linear(w.joint_channels * self.map_hw[0] * self.map_hw[1], w.lstm_input_size)
        self.lstm, self.actor, self.critic = actor_critic(w.lstm_input_size, w.hidden_size, num_actions)

    def input_gates(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        """Everything before the recurrence: the LSTM's input contribution ``W_ih x + b`` (N, 4H).

        With per-env (batched) weights the N rows must be env-major (all steps of env 0, then env 1, ...).
        """
        return self.gates_from_joint(self.joint_features(joint_map, target_vec, prev_action))

    def features(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        """The LSTM's input vector ``relu(lstm_input(flatten(joint conv [fused map, target, action])))`` (N, L)."""
        return F.relu(self.lstm_input(self.joint_features(joint_map, target_vec, prev_action)))

    def joint_features(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        """The flattened joint map ``relu(joint conv [relu(fusion conv), target, action])`` (N, C h w)."""
        x = F.relu(self.fusion(joint_map))
        hh, ww = x.shape[-2:]
        parts = [x]
        if self.target_embed is not None:
            t = F.relu(self.target_embed(target_vec))
            parts.append(t[:, :, None, None].expand(-1, -1, hh, ww))
        a = F.relu(self.action_embed(prev_action))
        parts.append(a[:, :, None, None].expand(-1, -1, hh, ww))
        return F.relu(self.joint(torch.cat(parts, 1))).flatten(1)

    def gates_from_joint(self, x: Tensor) -> Tensor:
        """Flattened joint maps (N, C h w) -> the LSTM's input gates ``W_ih relu(lstm_input x) + b`` (N, 4H)."""
        return batched_linear(F.relu(self.lstm_input(x)), self.lstm.weight_ih, self.lstm.bias)


class InteractionLoss(nn.Module):
    """SAVN's learned interaction loss L_int: a temporal conv net over the last k (hidden, policy) pairs."""

    def __init__(self, hidden_size: int, num_actions: int, channels: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(hidden_size + num_actions, channels, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv1d(channels, 1, kernel_size=1),
        )

    def forward(self, hidden: Tensor, probs: Tensor, mask: Tensor | None = None) -> Tensor:
        """``hidden (B, k, H)``, ``probs (B, k, A)`` -> per-row loss ``(B,)`` (squared output, summed).

        ``mask (B, k)`` bool: the steps that belong to the row's current episode (the last ones of the window).
        Masked steps enter as zeros and their outputs are dropped, which equals the loss of the shorter window:
        the convolution's own zero padding is what the first real step sees either way.
        """
        x = torch.cat([hidden, probs], -1)
        if mask is not None:
            x = x * mask.unsqueeze(-1).to(x.dtype)
        out = self.net(x.transpose(1, 2))
        if mask is not None:
            out = out * mask.unsqueeze(1).to(out.dtype)
        return out.pow(2).sum(dim=(1, 2))


# --- the whole model ------------------------------------------------------------------------------------


class MVFMModel(nn.Module):
    """Backbone + heads + PolicyCore + interaction loss; ``frozen_features`` is the cacheable part.

    Args:
        backbone: the feature extraction modality (``mvfm.perception.backbone.Backbone``).
        heads: perception heads by name (empty: the plain A3C baseline, a 1x1 conv on f_im).
        frame_hw: input frame (height, width): fixes the map size of the flatten layer.
        num_actions: size of the discrete action space.
        target_table: (num_classes, D) word vectors of the target classes, or None (env without targets).
        train_backbone / train_trunk: train the backbone / whole heads too (no feature caching then).
        interaction_hidden: channels of the interaction loss net (None: no meta-learning).
        fuse_backbone: also concatenate f_im itself to the head embeddings (off in the paper's Algorithm 1).
        embed_norm: normalise every block of the joint map (each head's embedding, f_im) on its own, per frame, to
            zero mean and unit variance before the concatenation (no parameters).
        core_factory: the policy core class, a :class:`Core` (default :class:`PolicyCore`; ``mvfm.rl.cores``
            registers them).
        core_kwargs: the widths (:class:`Widths`), and the core's own options (:meth:`Core.build_options`).

    A core class may declare ``inputs``, a tuple of frozen input names (:data:`FROZEN_INPUTS`): then the heads are
    not embedded at all (every head parameter is frozen; the heads serve frozen outputs such as the detector's
    score maps), ``frozen_features`` returns those inputs in that order (all cacheable per state), ``embed``
    concatenates them along channels into the joint map, and the core is also given ``input_channels``, the
    channels of each input (so that it can split the joint map back into its modalities). Episode inputs
    (:data:`EPISODE_INPUTS`: the target image's f_im, the scene) follow the frame inputs; the collector and the
    agent append them with :meth:`episode_features`.
    """

    target_table: Tensor | None
    """A buffer (moves with the model), or None for an env without targets."""

    def __init__(
        self,
        backbone: Backbone | GroundTruthBackbone,
        heads: dict[str, Head],
        frame_hw: tuple[int, int],
        num_actions: int,
        target_table: Tensor | None,
        train_backbone: bool = False,
        train_trunk: bool = False,
        interaction_hidden: int | None = 32,
        frozen_precision: str = "fp32",
        fuse_backbone: bool = False,
        embed_norm: bool = False,
        core_factory: type[Core] | None = None,
        **core_kwargs: Any,
    ) -> None:
        super().__init__()
        factory = core_factory or PolicyCore
        self.core_inputs: tuple[str, ...] = tuple(getattr(factory, "inputs", None) or ())
        unknown = [n for n in self.core_inputs if n not in FROZEN_INPUTS]
        if unknown:
            raise ValueError(f"core {factory.__name__} asks for unknown frozen input {unknown[0]!r}; "
                             f"choose from {', '.join(FROZEN_INPUTS)}")
        self.frame_inputs = tuple(n for n in self.core_inputs if n in FRAME_INPUTS)
        self.episode_inputs = tuple(n for n in self.core_inputs if n in EPISODE_INPUTS)
        if self.core_inputs != self.frame_inputs + self.episode_inputs:
            raise ValueError(f"core {factory.__name__}: the frame inputs {FRAME_INPUTS} come before the episode "
                             f"inputs {EPISODE_INPUTS} (got {self.core_inputs})")
        if "target_f_im" in self.episode_inputs and "f_im" not in self.frame_inputs:
            raise ValueError(f"core {factory.__name__}: target_f_im needs f_im among the frame inputs")
        if self.episode_inputs and (train_backbone or train_trunk):
            raise ValueError("a model with a target image trains on cached features only: model.train_backbone and "
                             "heads.train_trunk must be false")
        self.backbone = backbone
        self.heads = nn.ModuleDict(heads)
        self.head_names = tuple(heads)
        self.frame_hw = tuple(frame_hw)
        self.num_actions = num_actions
        for p in backbone.parameters():
            p.requires_grad_(train_backbone)
        for head in heads.values():  # the modules of self.heads, typed as heads
            policy = {id(p) for p in head.policy_parameters()}
            for p in head.parameters():  # a core with declared inputs uses no head embedding: all frozen
                p.requires_grad_(not self.core_inputs and (train_trunk or id(p) in policy))
        if target_table is not None:
            self.register_buffer("target_table", target_table.float().clone())
        else:
            self.target_table = None
        self.backbone.eval()
        for head in heads.values():
            head.eval()
        with torch.no_grad():
            f_im = backbone(torch.zeros(1, 3, *frame_hw))
        self.map_hw = tuple(f_im.shape[-2:])
        self.splits: dict[str, HeadSplit] = {}
        in_channels = 0
        for name, head in ({} if self.core_inputs else heads).items():
            split = HeadSplit(head, torch.randn_like(f_im))
            self.splits[name] = split
            with torch.no_grad():
                emb = head.embed(f_im)
            if tuple(emb.shape[-2:]) != self.map_hw:
                raise ValueError(
                    f"head {name!r} returns embeddings of size {tuple(emb.shape[-2:])}, but f_im is {self.map_hw}: "
                    "a head's embedding must be at f_im resolution (see mvfm/perception/head.py)"
                )
            if emb.shape[1] != head.embedding_channels:
                raise ValueError(f"head {name!r} declares embedding_channels={head.embedding_channels} but "
                                 f"returns {emb.shape[1]} channels")
            in_channels += head.embedding_channels
        self.fuse_backbone = bool(fuse_backbone and heads) and not self.core_inputs
        self.embed_norm = bool(embed_norm)
        if self.core_inputs:
            with torch.no_grad():
                channels = tuple(int(p.shape[1]) for p in self._frozen_inputs(f_im))
            channels += tuple({"target_f_im": int(f_im.shape[1]), "scene_index": 1}[n] for n in self.episode_inputs)
            core_kwargs = {**core_kwargs, "input_channels": channels}
            in_channels = sum(channels)
        elif not heads or self.fuse_backbone:
            in_channels += f_im.shape[1]
        self.fusion_in_channels = in_channels
        target_dim = 0 if target_table is None else int(target_table.shape[1])
        self.core = factory(in_channels, self.map_hw, num_actions, target_dim, **core_kwargs)
        hidden_size = self.core.hidden_size
        if not isinstance(hidden_size, int):
            raise TypeError(f"core {factory.__name__} must set an int hidden_size (got {hidden_size!r})")
        self.hidden_size = hidden_size
        self.interaction = (
            InteractionLoss(self.hidden_size, num_actions, interaction_hidden) if interaction_hidden else None
        )
        # with a frozen backbone every trainable head layer lies in a tail, so the trunks' output is a
        # deterministic function of the state and may be cached
        self.frozen_is_constant = not train_backbone
        # a head that could not be split keeps trainable layers after f_im: cache f_im for it
        self._needs_f_im = not heads or self.fuse_backbone or any(not s.split_ok for s in self.splits.values())
        if self.core_inputs:
            self._needs_f_im = "f_im" in self.core_inputs
        self.frozen_precision = frozen_precision
        self._frozen_dtype = torch.float32
        if frozen_precision != "fp32":
            from mvfm.perception.inference import DTYPES, cast_frozen

            if train_backbone or train_trunk:
                raise ValueError(f"frozen_precision={frozen_precision!r} needs a frozen backbone and head trunks "
                                 "(train_backbone and train_trunk false); use fp32 to train them")
            # frozen leaves only (the splits' graphs share these modules); an unsplit head runs its frozen
            # trunk inside the trainable tail on float32 inputs, so it stays float32
            self._frozen_dtype = DTYPES[frozen_precision]
            cast_frozen(self.backbone, self._frozen_dtype)
            for name, split in self.splits.items():
                if split.split_ok:
                    cast_frozen(self.heads[name], self._frozen_dtype)
            if self.core_inputs:  # the heads are wholly frozen
                for head in heads.values():
                    cast_frozen(head, self._frozen_dtype)

    def train(self, mode: bool = True) -> MVFMModel:
        """Frozen parts (backbone, head trunks) stay in eval mode: their BatchNorm statistics are fixed."""
        super().train(mode)
        self.backbone.eval()
        for head in self.heads.values():
            head.eval()
        return self

    def frozen_features(self, rgb: Tensor) -> tuple[Tensor, ...]:
        """(B, H, W, 3) uint8 frames -> the tensors the trainable part starts from (cacheable per state)."""
        return self.frozen_from_f_im(self.frozen_backbone(rgb))

    def frozen_backbone(self, rgb: Tensor) -> Tensor:
        """(B, H, W, 3) uint8 frames -> f_im in the frozen precision (what every head set on this backbone shares)."""
        return self.backbone(self.backbone.normalize(rgb).to(self._frozen_dtype))

    @property
    def frozen_is_f_im(self) -> bool:
        """Whether ``frozen_features`` is f_im alone (no head trunk or derived input after the backbone)."""
        return self.frozen_layout == ("f_im",)

    @property
    def frozen_layout(self) -> tuple[str, ...]:
        """The names of the tensors :meth:`frozen_features` returns, in order (what a feature table holds)."""
        if self.core_inputs:
            return self.frame_inputs
        trunks = [f"{name}.trunk" for name, split in self.splits.items() if split.split_ok]
        return (("f_im",) if self._needs_f_im else ()) + tuple(trunks)

    def frozen_from_f_im(self, f_im: Tensor) -> tuple[Tensor, ...]:
        """The frozen features computed from f_im (the head trunks, the core's derived inputs)."""
        if self.core_inputs:
            return tuple(p.float().contiguous() for p in self._frozen_inputs(f_im))
        parts: list[Tensor] = [f_im] if self._needs_f_im else []
        for split in self.splits.values():
            if split.split_ok:
                parts.extend(split.trunk(f_im))
        return tuple(p.float().contiguous() for p in parts)

    def _frozen_inputs(self, f_im: Tensor) -> list[Tensor]:
        """The core's declared frozen inputs computed from f_im (see :data:`FROZEN_INPUTS`)."""
        out = []
        for name in self.frame_inputs:
            if name == "f_im":
                out.append(f_im)
            elif name == "det_scores":
                from mvfm.rl.baselines.detection import det_score_maps

                if "det" not in self.heads:
                    raise ValueError("this architecture reads the detector's score maps: it needs the det head "
                                     "(heads.names=[det])")
                out.append(det_score_maps(self.heads["det"], f_im))
        return out

    def episode_features(self, target_parts: Sequence[Tensor] | None, scene_ids: Sequence[str]) -> tuple[Tensor, ...]:
        """The episode inputs of a batch (appended to its ``frozen_features``): ``target_parts``, the
        ``frozen_features`` of the target images (None: the core reads none), and the episodes' scene ids."""
        out: list[Tensor] = []
        for name in self.episode_inputs:
            if name == "target_f_im":
                if target_parts is None:
                    raise ValueError("this model reads the target image: the env must report target_frame_index "
                                     "(offline-graph mode) or observe 'target_rgb' (add it to the env's modalities)")
                out.append(target_parts[self.frame_inputs.index("f_im")])
            elif name == "scene_index":
                device = self.target_table.device if self.target_table is not None else self.backbone_device()
                scene_index = self.core.scene_index
                if not callable(scene_index):
                    raise TypeError(f"core {type(self.core).__name__} reads scene_index but has no scene_index method")
                idx = torch.tensor([float(scene_index(s)) for s in scene_ids], device=device)
                out.append(idx[:, None, None, None].expand(-1, 1, *self.map_hw).contiguous())
        return tuple(out)

    def backbone_device(self) -> torch.device:
        return next(iter(self.parameters()), torch.empty(0)).device

    def embed(self, parts: Sequence[Tensor]) -> Tensor:
        """Frozen features -> the joint map ``Concat(head embeddings)`` (or f_im for the baseline; the declared
        inputs concatenated along channels for a core with ``inputs``)."""
        if self.core_inputs:
            return parts[0] if len(parts) == 1 else torch.cat(list(parts), 1)
        i = 0
        f_im = None
        if self._needs_f_im:
            f_im, i = parts[0], 1
        if not self.head_names:
            assert f_im is not None  # no heads: _needs_f_im
            return self._normed(f_im)
        maps = []
        for split in self.splits.values():
            if split.split_ok:
                n = _n_outputs(split)
                maps.append(split.tail(*parts[i:i + n]))
                i += n
            else:
                assert f_im is not None  # an unsplit head: _needs_f_im
                maps.append(split.tail(f_im))
        if self.fuse_backbone:
            assert f_im is not None  # fuse_backbone: _needs_f_im
            maps.append(f_im)
        return torch.cat([self._normed(m) for m in maps], 1)

    def _normed(self, block: Tensor) -> Tensor:
        """``model.embed_norm``: one block of the joint map at zero mean and unit variance per frame (a layer norm
        without parameters), so that no block's scale drowns the others in the fusion conv."""
        return F.group_norm(block, 1) if self.embed_norm else block

    def target_vectors(self, target: Tensor | None) -> Tensor | None:
        if self.target_table is None or target is None:
            return None
        return self.target_table[target.long()]

    def initial_state(self, batch: int, device: torch.device | str = "cpu") -> tuple[Tensor, Tensor]:
        """Zero LSTM state (a new episode)."""
        z = torch.zeros(batch, self.hidden_size, device=device)
        return z, z.clone()

    def adaptable_parameters(self, modules: Sequence[str]) -> dict[str, nn.Parameter]:
        """``core`` parameter names -> parameters of the given PolicyCore modules (what meta-SGD adapts)."""
        out = {}
        for name, p in self.core.named_parameters():
            if name.split(".")[0] in modules:
                out[name] = p
        missing = [m for m in modules if not any(k.split(".")[0] == m for k in out)]
        if missing:
            raise ValueError(f"rl.meta_adapt: module {missing[0]!r} is not part of this model (e.g. no target "
                             f"embedding for an env without targets); choose from {', '.join(ADAPTABLE_MODULES)}")
        return out


def _n_outputs(split: HeadSplit) -> int:
    if not hasattr(split, "_n_out"):
        split._n_out = sum(1 for n in split.tail_fn.graph.nodes if n.op == "placeholder")
    return split._n_out
