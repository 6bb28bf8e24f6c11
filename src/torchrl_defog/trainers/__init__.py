"""Training: an offline hook-based loop, the DeFog stage hooks, checkpoints, DDP helpers."""
from .checkpoint import load_checkpoint, save_checkpoint
from .distributed import DistInfo, cleanup_distributed, init_distributed
from .hooks import CheckpointHook, DropMaskRefreshHook, EvalHook, FreezeTrunkHook, LogHook
from .trainer import OfflineTrainer, make_optimizer, sum_losses, warmup_schedule

__all__ = [
    "OfflineTrainer", "make_optimizer", "warmup_schedule", "sum_losses",
    "FreezeTrunkHook", "DropMaskRefreshHook", "EvalHook", "CheckpointHook", "LogHook",
    "save_checkpoint", "load_checkpoint", "DistInfo", "init_distributed", "cleanup_distributed",
]
