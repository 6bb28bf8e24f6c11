"""Training: an offline hook-based loop, the DeFog stage hooks, checkpoints, DDP helpers."""
from .._lazy import lazy_exports

_EXPORTS = {
    "OfflineTrainer": ".trainer", "make_optimizer": ".trainer", "warmup_schedule": ".trainer",
    "sum_losses": ".trainer",
    "FreezeTrunkHook": ".hooks", "DropMaskRefreshHook": ".hooks", "EvalHook": ".hooks",
    "CheckpointHook": ".hooks", "LogHook": ".hooks",
    "save_checkpoint": ".checkpoint", "load_checkpoint": ".checkpoint",
    "DistInfo": ".distributed", "init_distributed": ".distributed",
    "cleanup_distributed": ".distributed",
}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
