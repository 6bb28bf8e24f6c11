"""Evaluation: drop-rate sweeps, scores and plots."""
from .plot import aggregate_seeds, plot_drop_curves
from .sweep import DropRateSweep, evaluate_drop_rates, make_eval_env

__all__ = ["evaluate_drop_rates", "DropRateSweep", "make_eval_env", "plot_drop_curves", "aggregate_seeds"]
