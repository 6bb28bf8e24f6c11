"""torchrl_defog.envs: the env side of frame dropping (FrameDropTransform, FrameDelayTransform,
PredictedFrameTransform, which fills lost frames with a learned dynamics model), Atari preprocessing and the env registry (ids, reference scores).

Names are re-exported lazily, so importing :mod:`torchrl_defog.envs.registry` (pure data) does
not import torch.
"""
from .._lazy import lazy_exports

_EXPORTS = {"FrameDropTransform": ".frame_drop", "FrameDelayTransform": ".frame_delay",
            "PredictedFrameTransform": ".predicted_frame"}
__all__ = list(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
