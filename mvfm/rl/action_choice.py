"""How a trained agent (:class:`mvfm.rl.agent.MVFMAgent`) chooses each action from its policy: the choices and
their check, in a module that imports nothing heavy (``mvfm rl eval``'s parser and pipeline files read them)."""

from __future__ import annotations

ACTION_CHOICES = ("sample", "greedy", "confident-done")
"""How a trained agent (:class:`mvfm.rl.agent.MVFMAgent`) chooses an action from its policy's probabilities:
``sample`` draws it (A3C's and SAVN's evaluation); ``greedy`` takes the most probable one; ``confident-done`` draws
it, but says Done only when Done is the most probable action (a draw of Done otherwise is drawn again among the
other actions, in their proportions)."""


def check_action_choice(choice: str) -> str:
    """``choice`` if it is one of :data:`ACTION_CHOICES`; else ValueError naming them."""
    if choice not in ACTION_CHOICES:
        raise ValueError(f"unknown action choice {choice!r}: choose one of {', '.join(ACTION_CHOICES)}")
    return choice
