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
   times as many inner backward passes; on the shared clock it is one per k ticks. An episode shorter than k
   still gets its inner steps (docs/decisions.md, "rl/a3c.py: one clock for the inner steps"). With one env
   (evaluation) the clock is the episode's step count, exactly SAVN's schedule. ``RecurrentState.inner_steps``
   counts each episode's inner steps (logged).
4. On episode end the env's LSTM state, window and adaptation reset to theta.

The navigation loss (``a3c_loss``: policy loss + 0.5 value loss - 0.01 entropy with GAE) is taken on the
outputs computed at theta' and differentiated back to theta and to L_int's own parameters. The same inner updates
run when collecting rollouts and at evaluation time (first-order there: only the values are needed).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.func import functional_call

from mvfm.rl.model import MVFMModel, autograd_lstm_backward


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
    adapted: dict[str, Tensor] | None = None
    """Adapted-parameter name -> the envs' parameters stacked along the batch (B, ...) (None: meta-learning off)."""
    window_params: list[tuple[dict[str, Tensor], Tensor | None]] = field(default_factory=list)
    """What the window's rows were computed from, the tensors the inner step differentiates with respect to: the
    adapted parameters at the window's start (index None: all envs), then each restart's fresh copies of theta
    for the envs (index) whose episode restarted inside the window."""
    window_h: list[Tensor] = field(default_factory=list)
    window_p: list[Tensor] = field(default_factory=list)
    tick: int = 0
    """Steps taken by the whole batch (the clock of the inner steps)."""
    inner_steps: Tensor | None = None
    """(B,) long: inner meta-SGD steps taken in the current episode (None until the first inner step: zeros; so
    runs without meta-learning allocate nothing per step)."""

    def counted(self) -> Tensor:
        """``inner_steps``, zeros where none were recorded."""
        return self.inner_steps if self.inner_steps is not None else torch.zeros_like(self.steps)

    def detached(self, requires_grad: bool = False) -> RecurrentState:
        """A copy cut from the autograd graph (rollout boundary); adapted tensors become leaves."""
        adapted = None
        if self.adapted is not None:
            adapted = {k: v.detach().clone().requires_grad_(requires_grad) for k, v in self.adapted.items()}
        return RecurrentState(
            self.h.detach().clone(), self.c.detach().clone(), self.prev_action.clone(), self.steps.clone(),
            adapted, [] if adapted is None else [(adapted, None)], [w.detach() for w in self.window_h],
            [w.detach() for w in self.window_p], self.tick, None if self.inner_steps is None else self.inner_steps.clone(),
        )


    def rows(self, index: Tensor, prev_action: Tensor) -> RecurrentState:
        """The state of the envs ``index`` with ``prev_action`` as their previous action (for a value query)."""
        adapted = None if self.adapted is None else {k: v[index] for k, v in self.adapted.items()}
        return RecurrentState(self.h[index], self.c[index], prev_action, self.steps[index], adapted,
                              inner_steps=None if self.inner_steps is None else self.inner_steps[index])


def initial_state(model: MVFMModel, batch: int, meta: MetaSettings | None, device="cpu") -> RecurrentState:
    """A fresh episode for ``batch`` envs (adaptation = theta)."""
    h, c = model.initial_state(batch, device)
    adapted = None
    if meta is not None:
        adapted = {k: v.detach() for k, v in _fresh(model, batch, meta, collecting=False).items()}
    return RecurrentState(h, c, torch.full((batch,), -1, dtype=torch.long, device=device),
                          torch.zeros(batch, dtype=torch.long, device=device), adapted,
                          [] if adapted is None else [(adapted, None)])


def attach_to_theta(model: MVFMModel, state: RecurrentState, meta: MetaSettings) -> RecurrentState:
    """Re-express stored adapted parameters as ``theta + delta`` so that gradients reach theta (first order
    through the delta carried over a rollout boundary)."""
    assert state.adapted is not None  # a state made with meta settings carries adapted parameters
    theta = model.adaptable_parameters(meta.modules)
    adapted = {k: theta[k] + (v - theta[k]).detach() for k, v in state.adapted.items()}
    return RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted, [(adapted, None)],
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
        params.update(state.adapted)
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
    new = RecurrentState(h, c, state.prev_action, state.steps + 1, state.adapted, state.window_params,
                         list(state.window_h), list(state.window_p), state.tick + 1, state.inner_steps)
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
    adapted, window_params = state.adapted, state.window_params
    if adapted is not None and bool(done.any()):
        assert meta is not None  # adapted parameters exist only with meta-learning on (initial_state)
        envs = torch.nonzero(done).flatten()
        fresh = _fresh(model, len(envs), meta, collecting)
        adapted = _restarted(adapted, envs, fresh)
        window_params = [*window_params, (fresh, envs)]
    # window rows of a finished episode stay, masked out: an inner step reads only the new episode's rows
    return RecurrentState(state.h * keep, state.c * keep, prev, steps, adapted, window_params, state.window_h,
                          state.window_p, state.tick, inner_steps)


def _fresh(model: MVFMModel, n: int, meta: MetaSettings, collecting: bool) -> dict[str, Tensor]:
    """``n`` fresh copies of theta (n, ...) for envs whose episode restarts: leaves when ``collecting``, else copies
    that keep the graph to theta."""
    theta = model.adaptable_parameters(meta.modules)
    fresh = {k: p.unsqueeze(0).expand(n, *p.shape).clone() for k, p in theta.items()}
    if collecting:
        fresh = {k: v.detach().requires_grad_(True) for k, v in fresh.items()}
    return fresh


def _slots(batch: int, envs: Tensor) -> Tensor:
    """Each env's row in ``cat([per-env rows (batch), rows of envs])``: its own, or its row among ``envs``'."""
    slot = torch.arange(batch, device=envs.device)
    slot[envs] = batch + torch.arange(len(envs), device=envs.device)
    return slot


def _restarted(adapted: dict[str, Tensor], envs: Tensor, fresh: dict[str, Tensor]) -> dict[str, Tensor]:
    """``adapted`` with the rows ``envs`` replaced by ``fresh`` (differentiable with respect to both)."""
    slot = _slots(next(iter(adapted.values())).shape[0], envs)
    return {k: torch.cat([v, fresh[k]])[slot] for k, v in adapted.items()}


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
    the segment ends at an inner meta step; an env whose episode ends inside it runs a second time, at a fresh
    copy of theta, for the rows after the end), so only ``h @ W_hh`` and the cell run step by step: the weight gradients then
    come from a few large matrix products instead of one outer product per step. Returns logits (T, B, A), values (T, B) and the
    interaction losses of the inner steps. ``detach_critic``: the values are computed on hidden states cut from
    the graph, so the value loss trains the critic alone (the imitation stage: the trunk learns from the oracle).
    """
    second_order = meta is not None and create_graph and not meta.first_order
    with autograd_lstm_backward() if second_order else contextlib.nullcontext():  # see autograd_lstm_backward
        T, B = actions.shape
        state = attach_to_theta(model, init_state, meta) if meta is not None else init_state
        prev = torch.empty_like(actions)
        prev[0] = state.prev_action
        prev[1:] = torch.where(dones[:-1], torch.full_like(actions[1:], -1), actions[:-1])
        onehot = F.one_hot(prev.clamp_min(0), model.num_actions).to(joint.dtype) * (prev >= 0).unsqueeze(-1)
        target_vec = model.target_vectors(targets) if targets is not None else None
        k = meta.every_steps if meta is not None else 0
        # with meta-SGD an episode end changes that env's parameters (back to theta): either the segment ends there, or
        # the rows after it run again at fresh copies of theta (where the core allows rows at different parameters:
        # _mixes_rows)
        cut_at_ends = meta is not None and not _mixes_rows(model, state)
        at_joint = not cut_at_ends and state.adapted is not None and _mixes_at_joint(model, state.adapted)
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
            src = rows = None  # (B, S): the env of the virtual batch each (env, step) takes its outputs from; its rows
            if ended is not None and bool(ended.any()):
                # those envs start over from theta inside the segment: fresh copies (the inner step differentiates
                # with respect to them) for the rows after the env's last end. The segment runs on a virtual batch of
                # B + E envs: the B envs at their parameters, then the E ended envs again at their fresh copies; each
                # row takes its outputs from the copy it belongs to (one extra row per ended env's row up to the joint
                # conv, instead of a weight per row, which is much slower on the fusion conv: docs/decisions.md)
                assert state.adapted is not None and meta is not None
                ended_idx = torch.nonzero(ended).flatten()
                fresh = _fresh(model, len(ended_idx), meta, collecting=False)
                params = {name: torch.cat([p, fresh[name]]) for name, p in state.adapted.items()}
                after = torch.zeros(B, S, dtype=torch.bool, device=dones.device)
                after[:, 1:] = seg_dones[:-1].cumsum(0).transpose(0, 1) > 0
                slot = _slots(B, ended_idx)
                src = torch.where(after, slot.unsqueeze(1), torch.arange(B, device=dones.device).unsqueeze(1))
                rows = torch.cat([torch.arange(B * S, device=dones.device),
                                  (ended_idx.unsqueeze(1) * S + torch.arange(S, device=dones.device)).flatten()])
                cell_params = state.adapted
                adapted = {name: p[slot] for name, p in params.items()}  # = _restarted(state.adapted, ended_idx, fresh)
                last = S - 2 - seg_dones[:-1].flip(0).to(torch.int8).argmax(0)  # each env's last end in the segment
                seg_steps = torch.where(ended, (S - 1 - last).to(steps.dtype), steps + S)
                inner_steps = None if state.inner_steps is None else torch.where(
                    ended, torch.zeros_like(state.inner_steps), state.inner_steps)
                state = RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted,
                                       [*state.window_params, (fresh, ended_idx)], state.window_h, state.window_p,
                                       state.tick, inner_steps)
            else:
                params = cell_params = state.adapted or {}
                seg_steps = steps + S
            tv = None if target_vec is None else _virtual(_env_major(target_vec[t0:t1 + 1]), rows)
            inputs = (_virtual(_env_major(joint[t0:t1 + 1]), rows), tv, _virtual(_env_major(onehot[t0:t1 + 1]), rows))
            if src is not None and at_joint:
                # the layers after the joint conv are not adapted: they run once, on each row's own joint features
                x = functional_call(model.core, params, inputs, {"part": "joint_features"})
                x = _own(x.reshape(-1, S, x.shape[-1]), src).reshape(B * S, -1)
                gates_x = functional_call(model.core, cell_params, (x,), {"part": "gates_from_joint"}).reshape(B, S, -1)
            else:
                gates_x = functional_call(model.core, params, inputs, {"part": "input_gates"})
                gates_x = _own(gates_x.reshape(-1, S, gates_x.shape[-1]), src)
            keep = (~seg_dones).to(h.dtype).unsqueeze(-1)
            hidden, h, c = functional_call(model.core, cell_params, (gates_x, h, c, keep), {"part": "cells"})
            hidden_v = hidden if src is None else torch.cat([hidden, hidden[ended_idx]])
            logits, values = (_own(y, src) for y in functional_call(model.core, params, (hidden_v,), {"part": "heads_out"}))
            if detach_critic:
                values = _own(functional_call(model.core, params, (hidden_v.detach(),), {"part": "heads_out"})[1], src)
            logits_out.append(logits.transpose(0, 1))
            values_out.append(values.transpose(0, 1))
            tick += S
            if meta is not None:
                probs = torch.softmax(logits, -1)
                window_h = (state.window_h + [hidden[:, s] for s in range(S)])[-k:]
                window_p = (state.window_p + [probs[:, s] for s in range(S)])[-k:]
                state = RecurrentState(h, c, state.prev_action, seg_steps, state.adapted, state.window_params,
                                       window_h, window_p, tick, state.inner_steps)
                if tick % k == 0:
                    state, loss = _inner_update(model, state, meta, create_graph)
                    if loss is not None:
                        inner.append(loss)
                state = reset_done(model, state, actions[t1], dones[t1], meta, collecting=False)
                h, c, steps = state.h, state.c, state.steps
            t0 = t1 + 1
        return torch.cat(logits_out), torch.cat(values_out), inner


def _virtual(x: Tensor, rows: Tensor | None) -> Tensor:
    """Env-major rows (B * S, ...) -> the rows of :func:`unroll`'s virtual batch (all of them when ``rows`` is None)."""
    return x if rows is None else x[rows]


def _own(y: Tensor, src: Tensor | None) -> Tensor:
    """The virtual batch's outputs (B + E, S, ...) -> each (env, step)'s own (B, S, ...): ``y[src[b, s], s]``."""
    return y if src is None else y[src, torch.arange(y.shape[1], device=y.device).unsqueeze(0)]


def _mixes_at_joint(model: MVFMModel, params: dict[str, Tensor]) -> bool:
    """Where :func:`_mixes_rows` holds: whether the virtual batch's rows may be selected after the joint conv
    (PolicyCore's own input path, lstm_input not adapted), so that the layers after it run on the B envs' rows
    alone."""
    from mvfm.rl.model import PolicyCore

    return (getattr(type(model.core), "input_gates", None) is PolicyCore.input_gates
            and not any(n.startswith("lstm_input.") for n in params))


def _mixes_rows(model: MVFMModel, state: RecurrentState) -> bool:
    """Whether a segment may run on rows at different parameters (the B envs and their fresh copies, see
    :func:`unroll`): the core applies every adapted weight to its rows alone (PolicyCore, the recurrence's weights
    not adapted); otherwise segments end at episode ends."""
    from mvfm.rl.model import PolicyCore

    if state.adapted is None or not isinstance(model.core, PolicyCore):
        return False
    return not any(n.startswith("lstm.") for n in state.adapted)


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
    # the window's rows depend on its start's parameters and on each restart's fresh copies: the gradient of an
    # env's parameters is the sum of those (each row reads one of them; the others get zero)
    names = list(state.adapted)
    inputs = [params[n] for params, _ in state.window_params for n in names]
    grads = torch.autograd.grad(loss, inputs, create_graph=create_graph and not meta.first_order,
                                allow_unused=True, retain_graph=True)
    total: dict[str, Tensor] = {}
    gi = iter(grads)
    for _, envs in state.window_params:
        for name in names:
            g = next(gi)
            if g is None:
                continue
            if collecting or meta.first_order:
                g = g.detach()
            if envs is not None:
                total[name] = (total[name] if name in total else torch.zeros_like(state.adapted[name])).index_add(
                    0, envs, g)
            else:
                total[name] = total[name] + g if name in total else g
    adapted = {}
    for name, p in state.adapted.items():
        # envs without a step of their current episode in the window have no loss rows: their gradient is zero
        updated = p - meta.lr * total[name] if name in total else p
        adapted[name] = updated.detach().requires_grad_(True) if collecting else updated
    inner_steps = state.counted().clone()
    inner_steps[due_t] += 1
    new = RecurrentState(state.h, state.c, state.prev_action, state.steps, adapted, [(adapted, None)],
                         state.window_h, state.window_p, state.tick, inner_steps)
    return new, float(loss.detach()) / len(due)
