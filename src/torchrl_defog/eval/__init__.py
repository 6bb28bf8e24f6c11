"""Evaluation: drop-rate sweeps, scores and plots."""
from .._lazy import lazy_exports

_EXPORTS = {
    "evaluate_drop_rates": ".sweep", "DropRateSweep": ".sweep", "make_eval_env": ".sweep",
    "plot_drop_curves": ".plot", "plot_drop_grid": ".plot", "aggregate_seeds": ".plot",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
