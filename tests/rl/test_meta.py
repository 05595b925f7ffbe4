"""Meta-SGD: the inner step, its second-order gradient against finite differences, first vs second order."""

from __future__ import annotations

import pytest
import torch

from mvfm.rl import a3c
from mvfm.rl.model import InteractionLoss, LSTMCell, PolicyCore


class ToyModel(torch.nn.Module):
    """The parts of MVFMModel that a3c.step uses, tiny and in float64."""

    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.num_actions = 3
        self.hidden_size = 5
        self.core = PolicyCore(4, (2, 2), 3, 0, fused_channels=3, action_channels=2, joint_channels=3,
                               lstm_input_size=4, hidden_size=5).double()
        with torch.no_grad():  # a non-trivial policy so that the inner gradient matters
            self.core.actor.weight.normal_()
        self.interaction = InteractionLoss(5, 3, channels=4).double()

    def initial_state(self, batch, device="cpu"):
        z = torch.zeros(batch, self.hidden_size, dtype=torch.float64)
        return z, z.clone()

    def adaptable_parameters(self, modules):
        return {n: p for n, p in self.core.named_parameters() if n.split(".")[0] in modules}


def _episode(model, maps, meta, create_graph, collecting=False):
    """k steps, the inner update, then k more steps: the navigation 'loss' of the last steps."""
    state = a3c.initial_state(model, maps.shape[1], meta)
    state = a3c.attach_to_theta(model, state, meta)
    losses = []
    for t in range(maps.shape[0]):
        logits, value, state, _ = a3c.step(model, maps[t], None, state, meta, create_graph, collecting)
        state = a3c.reset_done(model, state, torch.zeros(maps.shape[1], dtype=torch.long),
                               torch.zeros(maps.shape[1], dtype=torch.bool), meta, collecting)
        if t >= meta.every_steps:
            losses.append((torch.log_softmax(logits, -1)[:, 1] + value).sum())
    return (torch.stack(losses).sum() if losses else torch.zeros((), dtype=torch.float64)), state


def _maps(steps=6, batch=2):
    g = torch.Generator().manual_seed(1)
    return torch.randn(steps, batch, 4, 2, 2, generator=g, dtype=torch.float64)


def test_inner_step_changes_adapted_parameters_not_the_originals():
    model = ToyModel()
    meta = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"))
    before = {n: p.detach().clone() for n, p in model.core.named_parameters()}
    _, state = _episode(model, _maps(3), meta, create_graph=True)
    for n, p in model.core.named_parameters():
        assert torch.equal(p, before[n]), f"theta {n} changed"
    for b in range(2):
        for n in ("fusion.weight", "actor.weight"):
            delta = (state.adapted[n][b] - before[n]).abs().max()
            assert delta > 1e-4, f"env {b}: {n} not adapted"
    # the two envs saw different inputs, so they adapted differently
    assert not torch.allclose(state.adapted["actor.weight"][0], state.adapted["actor.weight"][1])


def _set(p, idx, value):
    with torch.no_grad():
        p.view(-1)[idx] = value


def test_meta_gradient_matches_finite_differences():
    model = ToyModel()
    meta = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"))
    maps = _maps(6)
    loss, _ = _episode(model, maps, meta, create_graph=True)
    params = [model.core.fusion.weight, model.core.actor.weight, model.interaction.net[0].weight]
    grads = torch.autograd.grad(loss, params)
    eps = 1e-6
    checked = 0
    for p, g in zip(params, grads):
        for idx in (0, 5, 9):
            old = p.view(-1)[idx].item()
            _set(p, idx, old + eps)
            up, _ = _episode(model, maps, meta, create_graph=False)  # grad mode on: the inner step needs it
            _set(p, idx, old - eps)
            down, _ = _episode(model, maps, meta, create_graph=False)
            _set(p, idx, old)
            fd = (up - down).item() / (2 * eps)
            assert abs(fd - g.reshape(-1)[idx].item()) < 1e-7 + 1e-5 * abs(fd), (p.shape, idx, fd, g.reshape(-1)[idx].item())
            checked += abs(fd) > 1e-6
    assert checked >= 5, "most probed entries must have a non-zero gradient for the comparison to mean anything"
    assert grads[2].abs().max() > 1e-6, "the interaction loss gets a (second-order) gradient"
    # and the adaptation matters: without it (alpha = 0) the gradient is different
    no_meta = a3c.MetaSettings(every_steps=3, lr=0.0, modules=("fusion", "actor"))
    g0 = torch.autograd.grad(_episode(model, maps, no_meta, True)[0], params[1])[0]
    assert (g0 - grads[1]).abs().max() > 1e-4


def test_first_and_second_order_gradients_differ():
    model = ToyModel()
    maps = _maps(6)
    second = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"))
    first = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"), first_order=True)
    g2 = torch.autograd.grad(_episode(model, maps, second, True)[0], model.core.fusion.weight)[0]
    g1 = torch.autograd.grad(_episode(model, maps, first, True)[0], model.core.fusion.weight)[0]
    assert (g1 - g2).abs().max() > 1e-6 * g2.abs().max()
    # the forward values agree: only the gradient drops the second-order term
    v1 = _episode(model, maps, first, True)[0]
    v2 = _episode(model, maps, second, True)[0]
    assert torch.allclose(v1, v2)


def test_collection_replays_the_same_adaptation_as_training():
    model = ToyModel()
    meta = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"))
    maps = _maps(7)
    with torch.enable_grad():
        _, collected = _episode(model, maps, meta, create_graph=False, collecting=True)
    _, trained = _episode(model, maps, meta, create_graph=True)
    for n, v in collected.adapted.items():
        assert torch.allclose(v, trained.adapted[n], atol=1e-12)


def test_lstm_cell_matches_torch_and_has_double_backward():
    torch.manual_seed(0)
    cell = LSTMCell(6, 4).double()
    ref = torch.nn.LSTMCell(6, 4).double()
    with torch.no_grad():
        ref.weight_ih.copy_(cell.weight_ih)
        ref.weight_hh.copy_(cell.weight_hh)
        ref.bias_ih.copy_(cell.bias)
        ref.bias_hh.zero_()
    x = torch.randn(3, 6, dtype=torch.float64)
    h = torch.randn(3, 4, dtype=torch.float64)
    c = torch.randn(3, 4, dtype=torch.float64)
    h1, c1 = cell(x, h, c)
    h2, c2 = ref(x, (h, c))
    assert torch.allclose(h1, h2) and torch.allclose(c1, c2)
    (g,) = torch.autograd.grad(h1.pow(2).sum(), cell.weight_ih, create_graph=True)
    (gg,) = torch.autograd.grad(g.pow(2).sum(), cell.weight_hh)
    assert gg.abs().sum() > 0
    # per-row weights give the same result as shared ones
    w = cell.weight_ih.detach().expand(3, -1, -1).clone()
    hb, _ = torch.func.functional_call(cell, {"weight_ih": w}, (x, h, c))
    assert torch.allclose(hb, h1)


def test_lstm_sequence_with_a_shared_weight_has_autograd_s_derivatives_and_the_same_values():
    """LSTMCell.sequence's written-out backward (_SharedWeightSequence) against finite differences, to the second
    order (meta-SGD's inner step builds a graph of it), across state resets; its forward is the plain loop's."""
    from mvfm.rl.model import _SharedWeightSequence, _step, recur

    torch.manual_seed(3)
    B, S, H = 3, 5, 4
    keep = torch.ones(S, B, 1, dtype=torch.float64)
    keep[1, 0] = keep[3, 2] = 0.0  # episodes ending inside the sequence

    def leaves(dtype):
        return [torch.randn(*shape, dtype=dtype, requires_grad=True) for shape in ((B, S, 4 * H), (B, H), (B, H),
                                                                                    (H, 4 * H))]

    def sequence(gx, h, c, wt):
        return _SharedWeightSequence.apply(gx, h, c, wt, keep)

    assert torch.autograd.gradcheck(sequence, leaves(torch.float64))
    assert torch.autograd.gradgradcheck(sequence, leaves(torch.float64))
    gx, h, c, wt = leaves(torch.float32)
    ours = _SharedWeightSequence.apply(gx, h, c, wt, keep.float())
    plain = recur(lambda g, h, c: _step(g, h, c, wt), gx, h, c, keep.float())
    assert all(torch.equal(a, b) for a, b in zip(ours, plain))  # bit for bit
    weights = [torch.randn_like(t) for t in plain]
    g_ours = torch.autograd.grad(sum((w * t).sum() for w, t in zip(weights, ours)), (gx, h, c, wt))
    g_plain = torch.autograd.grad(sum((w * t).sum() for w, t in zip(weights, plain)), (gx, h, c, wt))
    assert all(torch.allclose(a, b, rtol=1e-5, atol=1e-6) for a, b in zip(g_ours, g_plain))
    cell = LSTMCell(6, H)
    assert type(cell.sequence(gx, h, c, keep.float())[0].grad_fn).__name__ == "_SharedWeightSequenceBackward"
    with torch.no_grad():  # collection: the plain loop, nothing kept for a backward
        assert cell.sequence(gx, h, c, keep.float())[0].grad_fn is None


def test_segment_unroll_equals_stepwise_with_episode_ends():
    model = ToyModel()
    T, B = 14, 3
    maps = _maps(T, B)
    g = torch.Generator().manual_seed(3)
    actions = torch.randint(0, 3, (T, B), generator=g)
    dones = torch.zeros(T, B, dtype=torch.bool)
    # with k = 3 the segments are 0-2, 3-5, 6-8, 9-11, 12-13: ends inside a segment (4), two inside one (6, 7),
    # at a segment's first step (9), inside and at the last step of one (10, 11)
    dones[4, 0] = dones[6, 0] = dones[7, 0] = dones[9, 2] = dones[10, 1] = dones[11, 1] = True
    metas = (None, a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor")),
             a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "lstm")))  # the last: segments cut at ends
    for meta in metas:
        state = a3c.initial_state(model, B, meta)
        s = a3c.attach_to_theta(model, state, meta) if meta is not None else state
        ref_logits, ref_values, ref_inner = [], [], []
        for t in range(T):
            lg, v, s, stats = a3c.step(model, maps[t], None, s, meta, create_graph=True)
            ref_logits.append(lg)
            ref_values.append(v)
            if "interaction_loss" in stats:
                ref_inner.append(stats["interaction_loss"])
            s = a3c.reset_done(model, s, actions[t], dones[t], meta, collecting=False)
        logits, values, inner = a3c.unroll(model, maps, None, actions, dones, state, meta, create_graph=True)
        assert torch.allclose(logits, torch.stack(ref_logits), atol=1e-10)
        assert torch.allclose(values, torch.stack(ref_values), atol=1e-10)
        if meta is not None:
            assert len(inner) == T // 3
            assert inner == pytest.approx(ref_inner, abs=1e-10)
            weights = [model.core.fusion.weight, *model.interaction.parameters()]
            g1 = torch.autograd.grad(values.sum() + logits[..., 0].sum(), weights, retain_graph=True)
            g2 = torch.autograd.grad(torch.stack(ref_values).sum() + torch.stack(ref_logits)[..., 0].sum(), weights)
            for a, b in zip(g1, g2):
                assert torch.allclose(a, b, atol=1e-9)
            assert any(a.abs().sum() > 0 for a in g1[1:])  # the interaction loss is meta-learned through them


class OwnInputPath(PolicyCore):
    """A core with its own input path (as SP's): unroll selects each row's copy after the whole path."""

    def input_gates(self, joint_map, target_vec, prev_action):
        return super().input_gates(joint_map, target_vec, prev_action) * 1.5


def test_segment_unroll_equals_stepwise_where_the_core_has_its_own_input_path():
    model = ToyModel()
    model.core.__class__ = OwnInputPath
    meta = a3c.MetaSettings(every_steps=3, lr=0.5, modules=("fusion", "actor"))
    assert a3c._mixes_rows(model, a3c.initial_state(model, 3, meta))
    assert not a3c._mixes_at_joint(model, model.adaptable_parameters(meta.modules))
    T, B = 9, 3
    maps = _maps(T, B)
    actions = torch.randint(0, 3, (T, B), generator=torch.Generator().manual_seed(4))
    dones = torch.zeros(T, B, dtype=torch.bool)
    dones[1, 0] = dones[4, 1] = dones[4, 2] = dones[7, 0] = True  # ends inside each segment of k = 3
    state = a3c.initial_state(model, B, meta)
    s = a3c.attach_to_theta(model, state, meta)
    ref_logits, ref_values = [], []
    for t in range(T):
        lg, v, s, _ = a3c.step(model, maps[t], None, s, meta, create_graph=True)
        ref_logits.append(lg)
        ref_values.append(v)
        s = a3c.reset_done(model, s, actions[t], dones[t], meta, collecting=False)
    logits, values, _ = a3c.unroll(model, maps, None, actions, dones, state, meta, create_graph=True)
    assert torch.allclose(logits, torch.stack(ref_logits), atol=1e-10)
    assert torch.allclose(values, torch.stack(ref_values), atol=1e-10)
    g1 = torch.autograd.grad(values.sum() + logits[..., 0].sum(), model.core.fusion.weight, retain_graph=True)[0]
    g2 = torch.autograd.grad(torch.stack(ref_values).sum() + torch.stack(ref_logits)[..., 0].sum(),
                             model.core.fusion.weight)[0]
    assert torch.allclose(g1, g2, atol=1e-9) and g1.abs().sum() > 0


def test_masked_interaction_loss_is_the_loss_of_the_shorter_window():
    torch.manual_seed(0)
    loss = InteractionLoss(5, 3, channels=4).double()
    hidden = torch.randn(3, 6, 5, dtype=torch.float64)
    probs = torch.softmax(torch.randn(3, 6, 3, dtype=torch.float64), -1)
    lengths = torch.tensor([6, 2, 1])
    mask = torch.arange(6).unsqueeze(0) >= (6 - lengths).unsqueeze(1)
    masked = loss(hidden, probs, mask)
    for b, m in enumerate(lengths.tolist()):
        short = loss(hidden[b:b + 1, 6 - m:], probs[b:b + 1, 6 - m:])
        assert torch.allclose(masked[b], short[0], atol=1e-12)
    assert torch.allclose(masked[0], loss(hidden[:1], probs[:1])[0])  # a full window is unchanged


def test_every_episode_gets_its_inner_steps_on_the_shared_clock():
    """Episodes of 2..9 steps at k = 4 starting at every phase: an episode of L steps gets one inner step per
    multiple of k among its ticks (floor or ceil of L/k), short ones included; each step reads only its own
    episode (checked through the loss of the masked window in the test above)."""
    model = ToyModel()
    k, B, T = 4, 3, 40
    meta = a3c.MetaSettings(every_steps=k, lr=0.5, modules=("fusion", "actor"))
    g = torch.Generator().manual_seed(5)
    lengths = [[int(x) for x in torch.randint(2, 10, (12,), generator=g)] for _ in range(B)]
    maps = _maps(T, B)
    state = a3c.initial_state(model, B, meta)
    state = state.detached(requires_grad=True)
    left = [lengths[b].pop(0) for b in range(B)]
    start = [0] * B
    got, expected, done_lengths = [], [], []
    with torch.enable_grad():
        for t in range(T):
            _, _, state, _ = a3c.step(model, maps[t], None, state, meta, False, collecting=True)
            done = torch.zeros(B, dtype=torch.bool)
            for b in range(B):
                left[b] -= 1
                if left[b] == 0:
                    done[b] = True
                    got.append(int(state.counted()[b]))
                    done_lengths.append(t + 1 - start[b])
                    expected.append(sum((s % k) == 0 for s in range(start[b] + 1, t + 2)))
                    left[b], start[b] = lengths[b].pop(0), t + 1
            state = a3c.reset_done(model, state, torch.zeros(B, dtype=torch.long), done, meta, collecting=True)
    assert got == expected and len(got) > 10
    # episodes shorter than k get inner steps too (a rule "an env takes part once its episode is >= k steps old"
    # would give them none)
    assert any(n > 0 for n, length in zip(got, done_lengths) if length < k)


def test_an_evaluated_meta_agent_reports_each_episodes_inner_steps():
    """One env at evaluation: the clock is the episode's step count, so an episode of L actions gets floor(L/k)
    inner steps (SAVN's schedule), recorded per episode; an agent without meta-learning records None."""
    from mvfm.envs.procroom.env import ProcRoomEnv
    from mvfm.evaluation.episodes import EvalEpisode
    from mvfm.evaluation.runner import run_episode
    from mvfm.rl.agent import MVFMAgent
    from mvfm.rl.build import probe_env
    from mvfm.rl.config import load_config, to_dict
    from mvfm.rl.lightning import MVFMLightning
    from tests.rl.conftest import TINY

    k = 3
    for meta in (True, False):
        cfg = load_config(None, [*TINY, "heads.names=[]", f"rl.meta={str(meta).lower()}", f"rl.meta_every_steps={k}",
                                 "env.name=procroom", "env.rooms=[bathroom_01]", "env.offline_cache_dir=null"])
        env_info = probe_env(cfg.env)
        torch.manual_seed(0)
        module = MVFMLightning(to_dict(cfg), env_info.to_dict())
        agent = MVFMAgent(module.model, cfg, env_info)
        env = ProcRoomEnv(rooms=["bathroom_01"], frame_size_px=cfg.env.frame_size_px)
        results = [run_episode(env, agent, EvalEpisode(i, i, None), max_steps=8) for i in range(4)]
        if meta:
            assert [r.inner_steps for r in results] == [r.steps // k for r in results]
            assert any(r.inner_steps for r in results)
        else:
            assert all(r.inner_steps is None for r in results)


def test_unroll_segments_end_at_inner_steps_not_at_episode_ends(monkeypatch):
    """With meta-SGD on the fusion and actor, an episode end inside a segment does not cut it (the env's rows run a
    second time, at theta, for the rows after the end: k extra rows per segment here); with the LSTM adapted it
    does (no extra rows)."""
    model = ToyModel()
    T, B = 12, 3
    maps = _maps(T, B)
    actions = torch.zeros(T, B, dtype=torch.long)
    dones = torch.zeros(T, B, dtype=torch.bool)
    dones[1, 0] = dones[4, 1] = dones[7, 2] = dones[10, 0] = True  # one end inside each segment of k = 3
    calls = []
    original = PolicyCore.joint_features

    def counted(self, *args):
        calls.append(args[0].shape[0])
        return original(self, *args)

    monkeypatch.setattr(PolicyCore, "joint_features", counted)
    for modules, segments, rows in ((("fusion", "actor"), T // 3, T * B + T), (("fusion", "lstm"), T // 3 + 4, T * B)):
        calls.clear()
        meta = a3c.MetaSettings(every_steps=3, lr=0.5, modules=modules)
        a3c.unroll(model, maps, None, actions, dones, a3c.initial_state(model, B, meta), meta, create_graph=True)
        assert len(calls) == segments
        assert sum(calls) == rows
