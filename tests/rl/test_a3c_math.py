"""GAE and the A3C loss (mvfm/rl/a3c.py) against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from mvfm.rl.a3c import a3c_loss, gae

REWARDS = torch.tensor([[1.0], [0.0], [2.0]])
VALUES = torch.tensor([[0.5], [1.0], [0.25]])
BOOTSTRAP = torch.tensor([2.0])
NOT_DONE = torch.zeros(3, 1, dtype=torch.bool)


def _column(x):
    return [round(float(v), 6) for v in x[:, 0]]


def test_gae_with_tau_1_is_the_n_step_return():
    # delta_2 = 2 + .5*2 - .25 = 2.75; delta_1 = 0 + .5*.25 - 1 = -.875; delta_0 = 1 + .5*1 - .5 = 1
    # A_2 = 2.75, A_1 = -.875 + .5*2.75 = .5, A_0 = 1 + .5*.5 = 1.25; R = A + V = 1.75, 1.5, 3 (= 1 + .5*1.5 ...)
    adv, ret = gae(REWARDS, VALUES, NOT_DONE, BOOTSTRAP, gamma=0.5, tau=1.0)
    assert _column(adv) == [1.25, 0.5, 2.75] and _column(ret) == [1.75, 1.5, 3.0]


def test_gae_lambda_discounts_later_deltas():
    # A_1 = -.875 + .5*.5*2.75 = -.1875, A_0 = 1 + .25*(-.1875) = .953125
    adv, _ = gae(REWARDS, VALUES, NOT_DONE, BOOTSTRAP, gamma=0.5, tau=0.5)
    assert _column(adv) == [0.953125, -0.1875, 2.75]


def test_a_done_cuts_the_return_and_a_truncation_bootstraps_it():
    dones = torch.tensor([[False], [True], [False]])
    # Done at t=1: R_1 = 0, A_1 = -1; A_0 = 1 + .5*(-1) = .5, R_0 = 1
    adv, ret = gae(REWARDS, VALUES, dones, BOOTSTRAP, gamma=0.5, tau=1.0)
    assert _column(adv) == [0.5, -1.0, 2.75] and _column(ret) == [1.0, 0.0, 3.0]
    # the step limit cut the episode at t=1, final observation valued .8: A_1 = .5*.8 - 1 = -.6, A_0 = 1 - .3
    cut = torch.tensor([[0.0], [0.8], [0.0]])
    adv, _ = gae(REWARDS, VALUES, dones, BOOTSTRAP, gamma=0.5, tau=1.0, truncated_values=cut)
    assert _column(adv) == [0.7, -0.6, 2.75]


def test_a3c_loss_terms_and_gradients():
    # one step, two envs, two actions with equal logits (log pi = -ln 2, entropy ln 2)
    logits = torch.zeros(1, 2, 2, requires_grad=True)
    values = torch.tensor([[0.5, 1.0]], requires_grad=True)
    out = a3c_loss(logits, values, actions=torch.tensor([[0, 1]]), rewards=torch.tensor([[1.0, 0.0]]),
                   dones=torch.tensor([[True, False]]), bootstrap=torch.tensor([0.0, 2.0]), gamma=0.5, tau=1.0,
                   value_coef=0.5, entropy_coef=0.01)
    # advantages: env 0: 1 - .5 = .5 (Done); env 1: .5*2 - 1 = 0; returns 1, 1
    ln2 = math.log(2)
    assert float(out["policy_loss"]) == pytest.approx(ln2 * 0.5 / 2)  # -(sum log pi_a * A) / B
    assert float(out["value_loss"]) == pytest.approx(0.5 * 0.25 / 2)  # 1/2 sum (R - V)^2 / B
    assert float(out["entropy"]) == pytest.approx(ln2)
    assert float(out["loss"]) == pytest.approx(0.25 * ln2 + 0.5 * 0.0625 - 0.01 * ln2)
    out["loss"].backward()
    # the critic gets value_coef * (V - R) / B; the actor (softmax - onehot) * A / B; the entropy's gradient is 0
    assert values.grad[0].tolist() == pytest.approx([-0.125, 0.0])
    assert logits.grad[0].tolist() == [pytest.approx([-0.125, 0.125]), pytest.approx([0.0, 0.0])]
    assert out["value_loss"].requires_grad  # the imitation stage trains the critic on it alone
