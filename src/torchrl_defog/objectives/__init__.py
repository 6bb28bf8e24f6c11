"""torchrl_defog.objectives: only what TorchRL's DT losses lack.

DeFog actors train with TorchRL's own :class:`~torchrl.objectives.DTLoss` (deterministic
actor, MSE) and :class:`~torchrl.objectives.OnlineDTLoss` (Gaussian actor, NLL + entropy),
which honour the padding mask through ``loss_mask_key`` (``"auto"`` picks up
``("collector", "mask")``). Added here: :class:`ReconstructionLoss` (auxiliary next-state /
return-to-go heads), :class:`DiscreteDTLoss` (cross-entropy for discrete actions) and
:class:`DynamicsLoss` (a :class:`~torchrl_defog.modules.DynamicsModel` on the dataset's
transitions).
"""
from .discrete import DiscreteDTLoss
from .dynamics import DynamicsLoss
from .reconstruction import ReconstructionLoss

__all__ = ["DiscreteDTLoss", "DynamicsLoss", "ReconstructionLoss"]
