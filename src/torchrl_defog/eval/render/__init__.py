"""Rollout videos of an agent under frame dropping: the true state and the observed (stale) one.

The paper's section 4.4 (Figures 5 and 6) shows a HalfCheetah at a 90% drop rate with the
observed state (a translucent ghost stuck several frames back) beside the true one, and a
"blind" run at 100% drop where the agent only ever saw the first frame. This module makes the
same pictures for any checkpoint:

1. :func:`record_rollout` runs the policy through the evaluation pipeline of
   :func:`~torchrl_defog.eval.make_eval_env` (``GymWrapper(SyncVectorEnv)`` -> ``DoubleToFloat``
   -> ``StepCounter`` -> ``InitTracker`` -> ``TargetReturn`` -> ``FrameDropTransform``) and
   records, per frame, the true MuJoCo state and the observation the policy received: the
   *held* value written by the :class:`~torchrl_defog.envs.FrameDropTransform`, never
   recomputed. No GL is needed for this part.
2. :class:`GhostRenderer` draws both bodies in one MuJoCo scene: the true body solid, the
   observed one as a translucent tinted ghost (its geoms are added to the same
   ``MjvScene`` with ``mjv_addGeoms`` from a second ``MjData``, so one render per frame).
3. :func:`render_frames` adds a caption band (step, drop span, dropped or delivered, return so
   far, how far the body moved since the last delivered frame); :func:`save_video` writes an
   MP4 (when an imageio ffmpeg / pyav encoder is installed) or a GIF, :func:`save_strip` a PNG
   strip of evenly spaced frames like the paper's Figure 5.

The ghost's state:
    The locomotion observations (Hopper, HalfCheetah, Walker2d) are ``qpos[1:] ++ qvel``: they
    exclude the x position ``qpos[0]`` (and Hopper/Walker2d clip ``qvel`` to [-10, 10]). The
    ghost's ``qpos[1:]`` and ``qvel`` are read back from the held observation. Its ``x`` is the
    true x *at the last delivered frame*, recorded from the true env whenever the transform
    reports a delivered frame (``frame_dropped == False``): that is the same bookkeeping the
    transform does for its held entries, applied to the one coordinate the observation lacks.
    So the ghost stands exactly where the body was when the agent last saw it, and falls
    behind while frames are dropped. (Only ``qpos`` matters for the picture; ``qvel`` is
    restored too, clipped as observed.)

Headless rendering:
    MuJoCo reads ``MUJOCO_GL`` when it is first imported. ``MUJOCO_GL=egl`` works headless
    (software rendering through Mesa's EGL where no GPU is present). ``MUJOCO_GL=osmesa``
    is the alternative (Debian: ``apt-get install libosmesa6``). With ``MUJOCO_GL`` unset and
    no display, this module picks EGL (else OSMesa) itself: it sets ``MUJOCO_GL=egl`` when
    imported before mujoco, and otherwise (torchrl imports mujoco) points mujoco's ``Renderer``
    at the EGL / OSMesa context when the first :class:`GhostRenderer` is made.
    Rendering needs the ``render`` extra (``pip install torchrl_defog[render]``: Pillow and
    imageio); MP4 also needs an encoder (``pip install imageio-ffmpeg``), else a GIF is
    written. :func:`render_unavailable_reason` says why rendering does not work here.

Speed: the cost of a frame is mostly MuJoCo's shadow map; the renderer uses a 1024 shadow map
(the models ask for 4096, which looks the same at these sizes and is several times slower in
software). See the README for measured times.
"""
from __future__ import annotations

# gl first: it sets MUJOCO_GL (headless) when imported before mujoco
from .gl import RenderUnavailableError  # isort: skip
from .api import RenderResult, render_checkpoint
from .captions import caption_lines, render_frames
from .encode import save_strip, save_video, strip_indices
from .record import RolloutRecord, ghost_state, record_rollout
from .scene import GHOST_RGBA, TRUE_RGBA, GhostRenderer, render_unavailable_reason

__all__ = [
    "RenderUnavailableError",
    "render_unavailable_reason",
    "RolloutRecord",
    "ghost_state",
    "record_rollout",
    "GhostRenderer",
    "caption_lines",
    "render_frames",
    "save_video",
    "save_strip",
    "strip_indices",
    "render_checkpoint",
    "RenderResult",
]
