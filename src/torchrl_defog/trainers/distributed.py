"""Data-parallel training with ``torch.distributed`` (DDP), launched by ``torchrun``.

Each rank samples its own batches with its own drop-mask stream (``seed + rank``); gradients are
averaged by :class:`~torch.nn.parallel.DistributedDataParallel` (see ``OfflineTrainer(...,
distributed=True)``), so the effective batch is ``world_size * batch_size``. Rank 0 alone
logs, evaluates and writes checkpoints.

Example (2 CPU processes, gloo backend)::

    torchrun --standalone --nproc_per_node 2 -m torchrl_defog.cli train --preset tiny --out runs/ddp
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import torch

__all__ = ["DistInfo", "init_distributed", "cleanup_distributed"]


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed() -> DistInfo:
    """Initialise the default process group when launched by ``torchrun`` (``WORLD_SIZE`` > 1).

    Uses the gloo backend on CPU and nccl when CUDA is available. Returns rank and world size;
    a plain (non-torchrun) launch returns ``DistInfo(0, 1)`` and initialises nothing.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
    return DistInfo(dist.get_rank(), dist.get_world_size())


def cleanup_distributed(info: DistInfo) -> None:
    if info.enabled:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.barrier()
            dist.destroy_process_group()
