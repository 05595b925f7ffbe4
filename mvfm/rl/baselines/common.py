"""What every baseline core shares: PolicyCore's call protocol (``part=``) and the A3C actor-critic outputs."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from mvfm.rl.model import actor_critic, recur


@dataclass(frozen=True)
class Widths:
    """The ``model.*`` widths every core is given (PolicyCore's keyword arguments and defaults); a baseline core
    takes them as ``**widths`` and reads the ones its architecture has."""

    fused_channels: int = 64
    target_channels: int = 64
    action_channels: int = 10
    joint_channels: int = 64
    lstm_input_size: int = 512
    hidden_size: int = 512


class ActorCriticCore(nn.Module):
    """Base of the baseline cores: subclasses build their input path and define :meth:`input_gates`;
    :meth:`add_outputs` adds the LSTM, the actor and the critic (A3C's initialisation)."""

    def add_outputs(self, lstm_input: int, hidden_size: int, num_actions: int) -> None:
        self.hidden_size = hidden_size
        self.num_actions = num_actions
        self.lstm, self.actor, self.critic = actor_critic(lstm_input, hidden_size, num_actions)

    def forward(self, *args: Tensor | None, part: str = "step"):
        """One whole step (``part="step"``) or one of ``input_gates``, ``cell``, ``cells``, ``heads_out`` (so that
        ``torch.func.functional_call`` can run any part)."""
        return getattr(self, part)(*args)

    def step(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor, h: Tensor, c: Tensor):
        """(B, C, h, w) joint map, (B, D) target vectors, (B, A) previous action, LSTM state -> logits, value, h, c."""
        h, c = self.cell(self.input_gates(joint_map, target_vec, prev_action), h, c)
        logits, value = self.heads_out(h)
        return logits, value, h, c

    def input_gates(self, joint_map: Tensor, target_vec: Tensor | None, prev_action: Tensor) -> Tensor:
        raise NotImplementedError  # pragma: no cover - every core defines its input path

    def cell(self, gates_x: Tensor, h: Tensor, c: Tensor) -> tuple[Tensor, Tensor]:
        return self.lstm.step(gates_x, h, c)

    def cells(self, gates_x: Tensor, h: Tensor, c: Tensor, keep: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """S steps of :meth:`cell`: gates_x (B, S, G), keep (S, B, 1) (0 resets the state after that step) ->
        hidden states (B, S, H) before the resets, and the final h, c."""
        if type(self).cell is ActorCriticCore.cell:
            return self.lstm.sequence(gates_x, h, c, keep)
        return recur(self.cell, gates_x, h, c, keep)

    def heads_out(self, h: Tensor) -> tuple[Tensor, Tensor]:
        return self.actor(h), self.critic(h).squeeze(-1)


class DetectionInputs:
    """Mixin of the cores on f_im and the detector's score maps (RPLS, SP): their frozen inputs, concatenated along
    channels in this order into the joint map (see :class:`mvfm.rl.model.MVFMModel`)."""

    inputs = ("f_im", "det_scores")


def split_inputs(core: nn.Module, in_channels: int, input_channels, n: int, what: str) -> tuple[int, ...]:
    """Check and return a core's ``input_channels`` (``n`` frozen inputs, see MVFMModel) summing to ``in_channels``."""
    if input_channels is None or len(input_channels) != n or sum(input_channels) != in_channels:
        raise ValueError(f"{type(core).__name__} needs input_channels=({what}) summing to {in_channels}, "
                         f"got {input_channels}")
    return tuple(int(c) for c in input_channels)
