"""Evaluation: fixed episode sets, the runner, SR/SPL (paper Eq. 3-4) with 95% CIs, reports and sweeps."""

from mvfm.evaluation.agents import Agent, OracleAgent, RandomAgent
from mvfm.evaluation.metrics import EpisodeResult, Evaluation, Summary, evaluate_results, spl_term, summarize
from mvfm.evaluation.runner import run_episode, run_evaluation

__all__ = [
    "Agent", "EpisodeResult", "Evaluation", "OracleAgent", "RandomAgent", "Summary", "evaluate_results",
    "run_episode", "run_evaluation", "spl_term", "summarize",
]
