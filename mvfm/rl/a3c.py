"""A3C with meta-SGD (paper III-D, Eq. 2, after SAVN), read top to bottom.

One policy step for a batch of envs (``step``):

1. ``core`` runs on the joint map with each env's *adapted* parameters ``theta'_b`` (``torch.func.functional_call``
   with per-env weights stacked along the batch), giving policy logits, a value and the next LSTM state.
2. The step's (LSTM hidden, action distribution) enters a per-env window of the last k steps.
3. Every k ticks of a clock shared by the batch, each env takes an inner SGD step on the learned interaction loss
   L_int over the steps of its *current* episode in its window (the last k, or fewer for an episode younger than
   k, the older rows masked out): ``theta'_b <- theta'_b - alpha * grad L_int`` (``create_graph=True`` for the
   second-order meta-gradient). So an episode of L steps gets floor(L/k) or ceil(L/k) inner steps, L/k on average,
   whatever its length: SAVN's schedule (a step at each k-th step of the episode) gives floor(L/k). Why one shared
   clock and not each env's own: with per-env steps at different ticks, an inner step would fire at almost every
   tick, each one a backward pass over the whole batch's window (the batched weights tie the envs together): k
   times as many inner backward passes (a count, not a measurement); on the shared clock it is one per k ticks.
   An earlier rule let an env take part only once its episode was at least k steps old, which skipped most short
   episodes (about 1 inner step per 2 episodes of 7 steps at k = 6). With one env (evaluation) the clock is the episode's step count,
   exactly SAVN's schedule. ``RecurrentState.inner_steps`` counts each episode's inner steps (logged).
4. On episode end the env's LSTM state, window and adaptation reset to theta.

The navigation loss (``a3c_loss``: policy loss + 0.5 value loss - 0.01 entropy with GAE) is taken on the
outputs computed at theta' and differentiated back to theta and to L_int's own parameters. The same inner updates
run when collecting rollouts and at evaluation time (first-order there: only the values are needed).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.func import functional_call

from mvfm.rl.model import MVFMModel


@dataclass
class MetaSettings:
    """Inner-loop settings (plain values, from ``RLConfig``)."""

    every_steps: int = 6
    """k: an inner step every k steps (see the module docstring for the schedule)."""
    lr: float = 1e-4
    """alpha."""
    modules: tuple[str, ...] = ("fusion", "joint", "actor")
    """PolicyCore modules adapted per env."""
    first_order: bool = False
    """Drop second-order terms."""


@dataclass
class RecurrentState:
    """Per-env recurrent state of the agent: LSTM, previous action, episode step count and meta-adaptation."""

    h: Tensor
    c: Tensor
    prev_action: Tensor
    """(B,) long; -1 after a reset (no previous action)."""
    steps: Tensor
    """(B,) long: steps taken in the current episode."""
    adapted: list[dict[str, Tensor]] | None = None
    """Per env: adapted-parameter name -> tensor (None: meta-learning off)."""
    window_h: list[Tensor] = field(default_factory=list)
    window_p: list[Tensor] = field(default_factory=list)
    tick: int = 0
    """Steps taken by the whole batch (the clock of the inner steps)."""
    inner_steps: Tensor | None = None
    """(B,) long: inner meta-SGD steps taken in the current episode (None until the first inner step: zeros; so
    runs without meta-learning allocate nothing per step)."""
    stacked: dict[str, Tensor] | None = None
    """``adapted`` stacked along the batch (name -> (B, ...)), built once per ``adapted`` list by
    :func:`core_forward` and carried by :func:`step` while the list is unchanged."""

    def counted(self) -> Tensor:
        """``inner_steps``, zeros where none were recorded."""
        return self.inner_steps if self.inner_steps is not None else torch.zeros_like(self.steps)

    def detached(self, requires_grad: bool = False) -> RecurrentState:
        """A copy cut from the autograd graph (rollout boundary); adapted tensors become leaves."""
        adapted = None
        if self.adapted is not None:
            adapted = [{k: v.detach().clone().requires_grad_(requires_grad) for k, v in a.items()}
                       for a in self.adapted]
        return RecurrentState(
            self.h.detach().clone(), self.c.detach().clone(), self.prev_action.clone(), self.steps.clone(),
            adapted, [w.detach() for w in self.window_h], [w.detach() for w in self.window_p], self.tick,
            None if self.inner_steps is None else self.inner_steps.clone(),
        )


    def rows(self, index: Tensor, prev_action: Tensor) -> RecurrentState:
        """The state of the envs ``index`` with ``prev_action`` as their previous action (for a value query)."""
        adapted = None if self.adapted is None else [self.adapted[i] for i in index.tolist()]
        return RecurrentState(self.h[index], self.c[index], prev_action, self.steps[index], adapted,
                              inner_steps=None if self.inner_steps is None else self.inner_steps[index])


def initial_state(model: MVFMModel, batch: int, meta: MetaSettings | None, device="cpu") -> RecurrentState:
    """A fresh episode for ``batch`` envs (adaptation = theta)."""
    h, c = model.initial_state(batch, device)
    adapted = None
    if meta is not None:
        theta = model.adaptable_parameters(meta.modules)
        adapted = [{k: p.detach().clone() for k, p in theta.items()} for _ in range(batch)]
    return RecurrentState(h, c, torch.full((batch,), -1, dtype=torch.long, device=device),
                          torch.zeros(batch, dtype=torch.long, device=device), adapted)


def attach_to_theta(model: MVFMModel, state: RecurrentState, meta: MetaSettings) -> RecurrentState:
    """Re-express stored adapted parameters as ``theta + delta`` so that gradients reach theta (first order
    through the delta carried over a rollout boundary)."""
    assert state.adapted is not None  # a state made with meta settings carries adapted parameters
    theta = model.adaptable_parameters(meta.modules)
    adapted = [{k: theta[k] + (v - theta[k]).detach() for k, v in a.items()} for a in state.adapted]
    return RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted,
                          list(state.window_h), list(state.window_p), state.tick, state.inner_steps)


def core_forward(model: MVFMModel, joint_map: Tensor, target_vec: Tensor | None, state: RecurrentState,
                 detach_theta: bool = False) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """PolicyCore at each env's adapted parameters -> logits, value, h, c (the state is not changed)."""
    prev = state.prev_action
    onehot = F.one_hot(prev.clamp_min(0), model.num_actions).to(joint_map.dtype) * (prev >= 0).unsqueeze(1)
    args = (joint_map, target_vec, onehot, state.h, state.c)
    if state.adapted is None and not detach_theta:
        return model.core(*args)
    params: dict[str, Tensor] = {}
    if detach_theta:
        params.update({k: p.detach() for k, p in model.core.named_parameters()})
    if state.adapted is not None:
        if state.stacked is None:
            state.stacked = _params_of(state.adapted)
        params.update(state.stacked)
    return functional_call(model.core, params, args)


def step(
    model: MVFMModel,
    joint_map: Tensor,
    target_vec: Tensor | None,
    state: RecurrentState,
    meta: MetaSettings | None,
    create_graph: bool,
    collecting: bool = False,
) -> tuple[Tensor, Tensor, RecurrentState, dict[str, float]]:
    """One policy step for all envs, including the inner meta-SGD update of envs at a multiple of k steps.

    ``collecting``: rollout collection / evaluation (theta detached, inner gradients first order, adapted
    parameters stay leaves). Returns logits, value, the new state (previous action not yet set) and stats.
    """
    logits, value, h, c = core_forward(model, joint_map, target_vec, state, detach_theta=collecting)
    new = RecurrentState(h, c, state.prev_action, state.steps + 1, state.adapted,
                         list(state.window_h), list(state.window_p), state.tick + 1, state.inner_steps, state.stacked)
    stats: dict[str, float] = {}
    if meta is None:
        return logits, value, new, stats
    k = meta.every_steps
    new.window_h = (new.window_h + [h])[-k:]
    new.window_p = (new.window_p + [torch.softmax(logits, -1)])[-k:]
    if new.tick % k != 0:
        return logits, value, new, stats
    new, loss = _inner_update(model, new, meta, create_graph, collecting)
    if loss is not None:
        stats["interaction_loss"] = loss
    return logits, value, new, stats


def reset_done(model: MVFMModel, state: RecurrentState, actions: Tensor, done: Tensor,
               meta: MetaSettings | None, collecting: bool) -> RecurrentState:
    """Set the previous action; reset LSTM state, window and adaptation of envs whose episode ended."""
    keep = (~done).to(state.h.dtype).unsqueeze(1)
    prev = torch.where(done, torch.full_like(actions, -1), actions)
    steps = torch.where(done, torch.zeros_like(state.steps), state.steps)
    inner_steps = None if state.inner_steps is None else torch.where(done, torch.zeros_like(steps), state.inner_steps)
    adapted = state.adapted
    if adapted is not None and bool(done.any()):
        assert meta is not None  # adapted parameters exist only with meta-learning on (initial_state)
        adapted = _restarted(model, adapted, done, meta, collecting)
    # window rows of a finished episode stay, masked out: an inner step reads only the new episode's rows
    return RecurrentState(state.h * keep, state.c * keep, prev, steps, adapted, state.window_h, state.window_p,
                          state.tick, inner_steps, state.stacked if adapted is state.adapted else None)


def _restarted(model: MVFMModel, adapted: list[dict[str, Tensor]], envs: Tensor, meta: MetaSettings,
               collecting: bool) -> list[dict[str, Tensor]]:
    """``adapted`` with the envs of the mask ``envs`` back at fresh copies of theta (their episode restarts):
    leaves when ``collecting``, else copies that keep the graph to theta."""
    theta = model.adaptable_parameters(meta.modules)
    adapted = list(adapted)
    for b in torch.nonzero(envs).flatten().tolist():
        if collecting:
            adapted[b] = {k: p.detach().clone().requires_grad_(True) for k, p in theta.items()}
        else:
            adapted[b] = {k: p.clone() for k, p in theta.items()}
    return adapted


def gae(rewards: Tensor, values: Tensor, dones: Tensor, bootstrap: Tensor, gamma: float, tau: float,
        truncated_values: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimates and returns over a (T, B) rollout (``dones[t]``: episode ended at t).

    ``truncated_values[t]``: the value of the final observation where the step limit cut the episode at t (0
    elsewhere): the return is bootstrapped from it, as at a rollout cut; a Done or a termination adds nothing.
    """
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    running = torch.zeros_like(bootstrap)
    next_value = bootstrap
    for t in reversed(range(T)):
        notdone = (~dones[t]).to(rewards.dtype)
        cut = 0.0 if truncated_values is None else truncated_values[t]
        delta = rewards[t] + gamma * (next_value * notdone + cut) - values[t]
        running = delta + gamma * tau * notdone * running
        adv[t] = running
        next_value = values[t]
    return adv, adv + values


def a3c_loss(logits: Tensor, values: Tensor, actions: Tensor, rewards: Tensor, dones: Tensor,
             bootstrap: Tensor, gamma: float = 0.99, tau: float = 1.0, value_coef: float = 0.5,
             entropy_coef: float = 0.01, truncated_values: Tensor | None = None) -> dict[str, Tensor]:
    """Actor-critic loss on a (T, B) rollout: summed over time, averaged over envs (one A3C worker each)."""
    adv, returns = gae(rewards, values.detach(), dones, bootstrap.detach(), gamma, tau, truncated_values)
    logp = torch.log_softmax(logits, -1)
    entropy = -(logp.exp() * logp).sum(-1)
    logp_a = logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    b = rewards.shape[1]
    policy_loss = -(logp_a * adv).sum() / b
    value_loss = 0.5 * (returns - values).pow(2).sum() / b
    entropy_sum = entropy.sum() / b
    loss = policy_loss + value_coef * value_loss - entropy_coef * entropy_sum
    # value_loss keeps its graph: the imitation stage trains the critic on it alone (logging detaches)
    return {"loss": loss, "policy_loss": policy_loss.detach(), "value_loss": value_loss,
            "entropy": entropy.mean().detach()}


def imitation_loss(logits: Tensor, oracle_actions: Tensor) -> dict[str, Tensor]:
    """Cross-entropy of the policy towards the oracle's actions (behaviour cloning / DAgger labels), summed over
    time and averaged over envs like ``a3c_loss``; steps without a label (-1) are left out."""
    labelled = oracle_actions >= 0
    b = oracle_actions.shape[1]
    logp = torch.log_softmax(logits, -1)
    nll = -logp.gather(-1, oracle_actions.clamp_min(0).unsqueeze(-1)).squeeze(-1) * labelled
    agree = (logits.argmax(-1) == oracle_actions) & labelled
    count = labelled.sum().clamp_min(1)
    return {"imitation_loss": nll.sum() / b, "imitation_nll": (nll.sum() / count).detach(),
            "oracle_agreement": (agree.sum() / count).detach().float()}


def _params(state: RecurrentState) -> dict[str, Tensor]:
    return {} if state.adapted is None else _params_of(state.adapted)


def _env_major(x: Tensor) -> Tensor:
    """(S, B, ...) -> (B * S, ...) with the rows of one env together (what batched weights need)."""
    return x.transpose(0, 1).reshape(-1, *x.shape[2:])


def unroll(
    model: MVFMModel,
    joint: Tensor,
    targets: Tensor | None,
    actions: Tensor,
    dones: Tensor,
    init_state: RecurrentState,
    meta: MetaSettings | None,
    create_graph: bool,
    detach_critic: bool = False,
) -> tuple[Tensor, Tensor, list[float]]:
    """The training-time recomputation of a (T, B) rollout: the same values as ``step`` applied T times.

    Everything before and after the recurrence is computed for a whole segment of steps at once (with meta-SGD
    the segment ends at an inner meta step; an env whose episode ends inside it gets theta as per-row weights
    for the rows after the end), so only ``h @ W_hh`` and the cell run step by step: the weight gradients then
    come from a few large matrix products instead of one outer product per step. Returns logits (T, B, A), values (T, B) and the
    interaction losses of the inner steps. ``detach_critic``: the values are computed on hidden states cut from
    the graph, so the value loss trains the critic alone (the imitation stage: the trunk learns from the oracle).
    """
    T, B = actions.shape
    state = attach_to_theta(model, init_state, meta) if meta is not None else init_state
    prev = torch.empty_like(actions)
    prev[0] = state.prev_action
    prev[1:] = torch.where(dones[:-1], torch.full_like(actions[1:], -1), actions[:-1])
    onehot = F.one_hot(prev.clamp_min(0), model.num_actions).to(joint.dtype) * (prev >= 0).unsqueeze(-1)
    target_vec = model.target_vectors(targets) if targets is not None else None
    k = meta.every_steps if meta is not None else 0
    # with meta-SGD an episode end changes that env's parameters (back to theta): either the segment ends there, or
    # the rows after it get theta as per-row weights (where those fit in memory: _rows_fit)
    cut_at_ends = meta is not None and not _rows_fit(model, state, B * k)
    logits_out, values_out, inner = [], [], []
    h, c, steps, tick = state.h, state.c, state.steps, state.tick
    t0 = 0
    while t0 < T:
        t1 = t0
        while t1 < T - 1 and not (meta is not None and ((tick + t1 - t0 + 1) % k == 0
                                                        or (cut_at_ends and bool(dones[t1].any())))):
            t1 += 1
        S = t1 - t0 + 1
        seg_dones = dones[t0:t1 + 1]
        ended = seg_dones[:-1].any(0) if meta is not None and S > 1 else None  # an episode ended before the last step
        if ended is not None and bool(ended.any()):
            # those envs start over from theta inside the segment: fresh copies (the inner step differentiates
            # with respect to them), used by the rows after the env's last end as per-row weights
            assert state.adapted is not None and meta is not None
            adapted = _restarted(model, state.adapted, ended, meta, collecting=False)
            after = torch.zeros(B, S, dtype=torch.bool, device=dones.device)
            after[:, 1:] = seg_dones[:-1].cumsum(0).transpose(0, 1) > 0
            params = _row_params(_params(state), _params_of(adapted), after)
            last = S - 2 - seg_dones[:-1].flip(0).to(torch.int8).argmax(0)  # each env's last end in the segment
            seg_steps = torch.where(ended, (S - 1 - last).to(steps.dtype), steps + S)
            inner_steps = None if state.inner_steps is None else torch.where(
                ended, torch.zeros_like(state.inner_steps), state.inner_steps)
            state = RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted, state.window_h,
                                   state.window_p, state.tick, inner_steps)
        else:
            params = _params(state)
            seg_steps = steps + S
        tv = None if target_vec is None else _env_major(target_vec[t0:t1 + 1])
        gates_x = functional_call(model.core, params, (_env_major(joint[t0:t1 + 1]), tv,
                                                       _env_major(onehot[t0:t1 + 1])),
                                  {"part": "input_gates"}).reshape(B, S, -1)
        keep = (~seg_dones).to(h.dtype).unsqueeze(-1)
        hidden, h, c = functional_call(model.core, params, (gates_x, h, c, keep), {"part": "cells"})
        logits, values = functional_call(model.core, params, (hidden,), {"part": "heads_out"})
        if detach_critic:
            values = functional_call(model.core, params, (hidden.detach(),), {"part": "heads_out"})[1]
        logits_out.append(logits.transpose(0, 1))
        values_out.append(values.transpose(0, 1))
        tick += S
        if meta is not None:
            probs = torch.softmax(logits, -1)
            window_h = (state.window_h + [hidden[:, s] for s in range(S)])[-k:]
            window_p = (state.window_p + [probs[:, s] for s in range(S)])[-k:]
            state = RecurrentState(h, c, state.prev_action, seg_steps, state.adapted, window_h, window_p, tick,
                                   state.inner_steps)
            if tick % k == 0:
                state, loss = _inner_update(model, state, meta, create_graph)
                if loss is not None:
                    inner.append(loss)
            state = reset_done(model, state, actions[t1], dones[t1], meta, collecting=False)
            h, c, steps = state.h, state.c, state.steps
        t0 = t1 + 1
    return torch.cat(logits_out), torch.cat(values_out), inner


_ROW_PARAMS_MAX_ELEMENTS = 1 << 24
"""Per-row adapted weights of one segment are built only up to this many elements (64 MB in fp32); beyond it
(e.g. the LSTM adapted) segments end at episode ends instead."""


def _rows_fit(model: MVFMModel, state: RecurrentState, rows: int) -> bool:
    """Whether per-row copies of the adapted parameters for ``rows`` rows stay within the bound, and the core
    applies every adapted weight to its rows alone (PolicyCore; the recurrence's weights never per row)."""
    from mvfm.rl.model import PolicyCore

    if state.adapted is None or not isinstance(model.core, PolicyCore):
        return False
    names = list(state.adapted[0])
    if any(n.startswith("lstm.") for n in names):
        return False
    return rows * sum(state.adapted[0][n].numel() for n in names) <= _ROW_PARAMS_MAX_ELEMENTS


def _params_of(adapted: list[dict[str, Tensor]]) -> dict[str, Tensor]:
    return {name: torch.stack([a[name] for a in adapted]) for name in adapted[0]}


def _row_params(before: dict[str, Tensor], after: dict[str, Tensor], is_after: Tensor) -> dict[str, Tensor]:
    """Per-env parameters (B, ...) -> per env-major row (B * S, ...): ``after``'s where ``is_after[b, s]``."""
    B, S = is_after.shape
    out = {}
    for name, p in before.items():
        m = is_after.reshape(B, S, *([1] * (p.dim() - 1)))
        out[name] = torch.where(m, after[name].unsqueeze(1), p.unsqueeze(1)).reshape(B * S, *p.shape[1:])
    return out


def _inner_update(model: MVFMModel, state: RecurrentState, meta: MetaSettings, create_graph: bool,
                  collecting: bool = False) -> tuple[RecurrentState, float | None]:
    """theta'_b <- theta'_b - alpha * grad L_int(window_b) for every env with at least one step of its current
    episode in the window; L_int reads only those steps (up to k, the older rows masked)."""
    n = len(state.window_h)
    if n == 0:
        return state, None
    lengths = state.steps.clamp(max=min(meta.every_steps, n))
    due_t = torch.nonzero(lengths > 0).flatten()
    due = due_t.tolist()
    if not due:
        return state, None
    hid = torch.stack(state.window_h, 1)[due_t]
    probs = torch.stack(state.window_p, 1)[due_t]
    mask = torch.arange(n, device=hid.device).unsqueeze(0) >= (n - lengths[due_t]).unsqueeze(1)
    if model.interaction is None:
        raise ValueError("meta-learning's inner steps need the model's interaction loss: build the model with "
                         "interaction_hidden (rl.meta=true does)")
    assert state.adapted is not None  # a state made with meta settings carries adapted parameters
    with torch.enable_grad():
        loss = model.interaction(hid, probs, mask).sum()
    if not loss.requires_grad:
        return state, None
    names = list(state.adapted[0])
    inputs = [state.adapted[b][n] for b in due for n in names]
    grads = torch.autograd.grad(loss, inputs, create_graph=create_graph and not meta.first_order,
                                allow_unused=True, retain_graph=True)
    adapted = list(state.adapted)
    gi = iter(grads)
    for b in due:
        updated = {}
        for name in names:
            g = next(gi)
            p = adapted[b][name]
            if g is None:
                updated[name] = p
                continue
            if collecting or meta.first_order:
                g = g.detach()
            updated[name] = p - meta.lr * g
            if collecting:
                updated[name] = updated[name].detach().requires_grad_(True)
        adapted[b] = updated
    inner_steps = state.counted().clone()
    inner_steps[due_t] += 1
    new = RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted, state.window_h,
                         state.window_p, state.tick, inner_steps)
    return new, float(loss.detach()) / len(due)
