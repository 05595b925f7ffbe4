"""A3C-LSTM (Mnih et al. 2016) conditioned on the target (Zhu et al. 2017): the plain actor-critic baseline.

``f_im -> 1x1 conv -> flatten -> linear`` (the image vector) ``|| linear(GloVe(target))`` -> LSTM -> policy, value.
Unlike SAVN's model (MVFM's :class:`~mvfm.rl.model.PolicyCore` with no heads) the target is not tiled over the
map and mixed by a pointwise conv, and the previous action is not an input: the image and the target meet only in
the LSTM's input, as in A3C's target-driven variants.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mvfm.rl.model import Linear, LSTMCell, PointwiseConv, batched_linear


class A3CCore(nn.Module):
    """The A3C baseline's trainable part on the frozen feature map (PolicyCore's constructor and parts)."""

    def __init__(
        self,
        in_channels: int,
        map_hw: tuple[int, int],
        num_actions: int,
        target_dim: int,
        fused_channels: int = 64,
        target_channels: int = 64,
        action_channels: int = 10,
        joint_channels: int = 64,
        lstm_input_size: int = 512,
        hidden_size: int = 512,
    ) -> None:
        super().__init__()
        del action_channels, joint_channels  # no previous-action input and no joint conv in A3C
        self.map_hw = tuple(map_hw)
        self.num_actions = num_actions
        self.hidden_size = hidden_size
        self.fusion = PointwiseConv(in_channels, fused_channels)
        self.image_fc = Linear(fused_channels * self.map_hw[0] * self.map_hw[1], lstm_input_size)
        self.target_embed = Linear(target_dim, target_channels) if target_dim > 0 else None
        self.lstm = LSTMCell(lstm_input_size + (target_channels if target_dim > 0 else 0), hidden_size)
        self.actor = Linear(hidden_size, num_actions)
        self.critic = Linear(hidden_size, 1)
        with torch.no_grad():  # near-uniform initial policy (A3C's normalised-column init, scale 0.01)
            self.actor.weight.mul_(0.01 / self.actor.weight.norm(dim=1, keepdim=True).clamp_min(1e-8))
            self.actor.bias.zero_()
            self.critic.bias.zero_()

    def forward(self, *args: Tensor | None, part: str = "step"):
        """One whole step (``part="step"``) or one of ``input_gates``, ``cell``, ``heads_out``."""
        return getattr(self, part)(*args)

    def step(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor, h: Tensor, c: Tensor):
        """(B, C, h, w) map, (B, D) target vectors, previous action (unused), LSTM state -> logits, value, h, c."""
        h, c = self.cell(self.input_gates(joint_map, target_vec, prev_action), h, c)
        logits, value = self.heads_out(h)
        return logits, value, h, c

    def input_gates(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        """The LSTM's input contribution ``W_ih [image vector, target vector] + b`` (N, 4H)."""
        del prev_action
        x = F.relu(self.image_fc(F.relu(self.fusion(joint_map)).flatten(1)))
        if self.target_embed is not None:
            x = torch.cat([x, F.relu(self.target_embed(target_vec))], 1)
        return batched_linear(x, self.lstm.weight_ih, self.lstm.bias)

    def cell(self, gates_x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        return self.lstm.step(gates_x, h, c)

    def heads_out(self, h: Tensor) -> tuple[Tensor, Tensor]:
        return self.actor(h), self.critic(h).squeeze(-1)
