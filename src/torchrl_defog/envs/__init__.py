"""torchrl_defog.envs: the env side of frame dropping (FrameDropTransform) and env factories."""
from .frame_delay import FrameDelayTransform
from .frame_drop import FrameDropTransform

__all__ = ["FrameDropTransform", "FrameDelayTransform"]
