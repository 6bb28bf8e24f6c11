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

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Tuple, Union

import numpy as np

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


def _headless() -> bool:
    return sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _default_gl() -> None:
    # MuJoCo picks its GL backend when first imported; headless Linux needs egl or osmesa.
    if "mujoco" not in sys.modules and not os.environ.get("MUJOCO_GL") and _headless():
        os.environ["MUJOCO_GL"] = "egl"


_default_gl()


def _headless_gl_fallback() -> Optional[str]:
    """MUJOCO_GL unset on a headless Linux machine, but mujoco already imported (importing
    torchrl imports it) with its default GLFW backend, which needs a display: point mujoco's
    ``Renderer`` at its EGL context, else OSMesa, whichever opens. Returns the backend used."""
    if os.environ.get("MUJOCO_GL") or not _headless():
        return None
    import importlib

    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:
        return None
    for name in ("egl", "osmesa"):
        try:
            module = importlib.import_module(f"mujoco.{name}")
            probe = module.GLContext(1, 1)
            probe.free()
        except Exception:
            continue
        gl_context.GLContext = module.GLContext
        os.environ["MUJOCO_GL"] = name
        return name
    return None

# true body: the paper's purple-blue; observed ghost: translucent orange
TRUE_RGBA = (0.42, 0.36, 0.86, 1.0)
GHOST_RGBA = (1.0, 0.55, 0.1, 0.45)

# camera per env: distance, elevation (the camera tracks the true torso, side view)
_CAMERAS = {
    "hopper": (3.0, -12.0),
    "walker2d": (3.5, -12.0),
    "halfcheetah": (3.4, -12.0),
}


class RenderUnavailableError(RuntimeError):
    """Rendering is not possible here (no GL backend, or the ``render`` extra is missing)."""


_GL_HELP = (
    "set MUJOCO_GL=egl (headless, Mesa EGL) or MUJOCO_GL=osmesa (Debian: apt-get install "
    "libosmesa6) before mujoco is first imported"
)


def _require_pillow():
    try:
        from PIL import Image, ImageDraw, ImageFont  # noqa: F401
    except ImportError as err:
        raise RenderUnavailableError(
            f"rendering needs Pillow ({err}); install the extra: pip install 'torchrl_defog[render]'"
        ) from None
    return Image, ImageDraw, ImageFont


def render_unavailable_reason(env: str = "hopper") -> Optional[str]:
    """``None`` when a tiny MuJoCo scene renders here, else a one-line reason (with the fix).

    Examples:
        >>> reason = render_unavailable_reason()
        >>> reason is None or isinstance(reason, str)
        True
    """
    try:
        _require_pillow()
        r = GhostRenderer(env, width=16, height=16)
        try:
            r.render(r.model.qpos0.copy())
        finally:
            r.close()
    except RenderUnavailableError as err:
        return str(err)
    return None


# -- recording ------------------------------------------------------------------------------------
@dataclass
class RolloutRecord:
    """One recorded episode: per frame ``t = 0..T`` (frame 0 is the reset state).

    Attributes:
        env: short env name (``"halfcheetah"``); ``env_id``: its gymnasium id.
        drop: the drop condition (``repr`` of the drop process) and ``drop_rate`` its rate.
        true_qpos, true_qvel: the true MuJoCo state after step ``t``, ``[T + 1, nq]`` / ``[T + 1, nv]``.
        observation: the observation the policy received at frame ``t``, as written by the
            ``FrameDropTransform`` (held while frames are dropped), ``[T + 1, obs_dim]``.
        held_x: true x position (``qpos[0]``) at the last delivered frame, ``[T + 1]``.
        dropped: whether frame ``t`` was dropped; ``drop_span``: the transform's ``k_t``.
        reward: true reward of step ``t`` (0 for frame 0), ``[T + 1]``.
        done: whether the episode ended at the last frame; ``seed``, ``episode``: which episode.
    """

    env: str
    env_id: str
    drop: str
    drop_rate: float
    true_qpos: np.ndarray
    true_qvel: np.ndarray
    observation: np.ndarray
    held_x: np.ndarray
    dropped: np.ndarray
    drop_span: np.ndarray
    reward: np.ndarray
    done: bool = False
    seed: int = 0
    episode: int = 0
    dt: float = 0.05
    timing: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.true_qpos.shape[0])

    @property
    def steps(self) -> int:
        return len(self) - 1

    @property
    def returns(self) -> np.ndarray:
        """Return so far at each frame (true rewards), ``[T + 1]``."""
        return np.cumsum(self.reward)

    def ghost(self, t: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(qpos, qvel)`` of the observed (ghost) body at frame ``t``."""
        return ghost_state(self.observation[t], self.held_x[t], self.true_qpos.shape[1])

    def last_delivered(self) -> np.ndarray:
        """Index of the last delivered frame at each frame, ``[T + 1]``."""
        return np.arange(len(self)) - self.drop_span

    def forward_since_delivered(self) -> np.ndarray:
        """How far (m) the true body moved forward since the last delivered frame, ``[T + 1]``."""
        return self.true_qpos[:, 0] - self.held_x

    def blind_summary(self) -> dict:
        """Forward progress since the last delivered frame at the end of the record (for the
        100% drop "blind" run: since frame 0) and the step at which the body was furthest
        forward (how long it kept moving forward)."""
        start = int(self.last_delivered()[-1])
        x = self.true_qpos[start:, 0]
        furthest = start + int(np.argmax(x))
        return {
            "blind_since": start,
            "blind_steps": self.steps - start,
            "forward_m": float(x[-1] - x[0]),
            "furthest_step": furthest,
            "furthest_m": float(x.max() - x[0]),
        }


def ghost_state(observation, held_x: float, nq: int) -> Tuple[np.ndarray, np.ndarray]:
    """``(qpos, qvel)`` of a locomotion body from its observation ``qpos[1:] ++ qvel`` and ``x``.

    Args:
        observation: the observation (``nq - 1 + nv`` values).
        held_x: the x position to place the body at (``qpos[0]``, absent from the observation).
        nq: the model's ``nq``.

    Examples:
        >>> import numpy as np
        >>> qpos, qvel = ghost_state(np.arange(5.0), 10.0, nq=3)
        >>> qpos.tolist(), qvel.tolist()
        ([10.0, 0.0, 1.0], [2.0, 3.0, 4.0])
    """
    obs = np.asarray(observation, dtype=np.float64).reshape(-1)
    if obs.shape[0] < nq - 1:
        raise ValueError(f"observation has {obs.shape[0]} values, expected at least nq - 1 = {nq - 1}")
    qpos = np.concatenate([[float(held_x)], obs[: nq - 1]])
    return qpos, obs[nq - 1:].copy()


def _check_layout(env_name: str, model, obs_dim: int) -> None:
    if obs_dim != model.nq - 1 + model.nv:
        raise ValueError(
            f"render: env {env_name!r} has observations of size {obs_dim}, not nq - 1 + nv = "
            f"{model.nq - 1 + model.nv} (qpos[1:] ++ qvel); only MuJoCo locomotion envs with that "
            "layout (hopper, halfcheetah, walker2d) can be drawn from their observations"
        )


@dataclass
class _Frame:
    qpos: np.ndarray
    qvel: np.ndarray
    obs: np.ndarray
    held_x: float
    dropped: bool
    span: int
    reward: float


def _frame(td, data, held_x, reward) -> _Frame:
    return _Frame(
        qpos=data.qpos.copy(), qvel=data.qvel.copy(),
        obs=td.get("observation").reshape(-1).double().numpy().copy(),
        held_x=held_x, dropped=bool(td.get("frame_dropped").reshape(())),
        span=int(td.get("drop_span").reshape(())), reward=reward,
    )


def record_rollout(
    policy: Callable,
    env: str = "halfcheetah",
    *,
    drop_rate: float = 0.9,
    process=None,
    steps: int = 200,
    seed: int = 0,
    episode: int = 0,
    target_return: float = 12000.0,
) -> RolloutRecord:
    """Run ``policy`` for one episode (at most ``steps`` steps) and record true and observed states.

    The env is the evaluation pipeline (:func:`~torchrl_defog.eval.make_eval_env`) with one
    sub-env, seeded and drop-streamed as episode ``episode`` of ``defog eval --seed seed``, so
    the video shows an episode of the evaluation. The record stops at the episode's end.

    Args:
        policy: TensorDict module mapping the env's TensorDict to one with ``"action"``
            (e.g. ``load_agent(path).inference``); ``reset()`` is called first if it has one.
        env: short name (``hopper``, ``halfcheetah``, ``walker2d``) or gymnasium id.
        drop_rate: Bernoulli drop rate (1.0: only the first frame is delivered).
        process: a :class:`~torchrl_defog.drop.DropProcess` instead of ``drop_rate``.
        steps: at most this many env steps (the record has ``steps + 1`` frames unless the
            episode ends earlier).

    Examples:
        >>> import torch
        >>> from torchrl_defog.eval.render import record_rollout
        >>> def still(td):
        ...     td["action"] = torch.zeros(*td.batch_size, 6)
        ...     return td
        >>> rec = record_rollout(still, "halfcheetah", drop_rate=0.5, steps=6)
        >>> len(rec), rec.observation.shape, bool(rec.dropped[0])
        (7, (7, 17), False)
    """
    import torch
    from torchrl.envs.utils import step_mdp

    from ..datasets.registry import env_entry
    from ..drop import as_drop_process
    from .sweep import condition_key, make_eval_env

    spec = env_entry(env)
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    proc = process if process is not None else as_drop_process(drop_rate)
    t0 = time.perf_counter()
    tenv = make_eval_env(
        spec.env_id, [int(seed) + int(episode)], processes=[proc],
        stream_ids=[condition_key(proc) * 1_000_003 + int(episode)],  # as evaluate_drop_rates
        target_return=float(target_return), seed=int(seed), max_steps=steps,
    )
    frames: List[_Frame] = []
    done = False
    try:
        mj = tenv.base_env._env.envs[0].unwrapped
        _check_layout(spec.name, mj.model, int(tenv.observation_spec["observation"].shape[-1]))
        if hasattr(policy, "eval"):
            policy.eval()
        if hasattr(policy, "reset"):
            policy.reset()
        with torch.no_grad():
            td = tenv.reset()
            held_x = float(mj.data.qpos[0])  # the reset frame is always delivered
            frames.append(_frame(td, mj.data, held_x, 0.0))
            for _ in range(steps):
                td = tenv.step(policy(td))
                nxt = td.get("next")
                if not bool(nxt.get("frame_dropped").reshape(())):
                    held_x = float(mj.data.qpos[0])  # delivered: the ghost moves to the true x
                frames.append(_frame(nxt, mj.data, held_x, float(nxt.get("reward").reshape(()))))
                if bool(nxt.get("done").reshape(())):
                    # ended by the env (not by reaching ``steps``, which truncates too)
                    done = bool(nxt.get("terminated").reshape(())) or len(frames) - 1 < steps
                    break
                td = step_mdp(td)
        dt = float(mj.dt)
    finally:
        tenv.close()
    return RolloutRecord(
        env=spec.name, env_id=spec.env_id, drop=repr(proc), drop_rate=float(proc.drop_rate),
        true_qpos=np.stack([f.qpos for f in frames]), true_qvel=np.stack([f.qvel for f in frames]),
        observation=np.stack([f.obs for f in frames]), held_x=np.array([f.held_x for f in frames]),
        dropped=np.array([f.dropped for f in frames]), drop_span=np.array([f.span for f in frames], dtype=np.int64),
        reward=np.array([f.reward for f in frames]), done=done, seed=int(seed), episode=int(episode), dt=dt,
        timing={"record_s": time.perf_counter() - t0},
    )


# -- rendering ------------------------------------------------------------------------------------
class GhostRenderer:
    """Renders a MuJoCo locomotion body (solid) with a translucent ghost of a second state.

    One ``mujoco.Renderer`` scene: the true state's geoms (tinted ``true_rgba``), then the
    ghost's dynamic geoms (from a second ``MjData``, ``mjv_addGeoms``) tinted ``ghost_rgba``.
    The camera tracks the true torso from the side.

    Args:
        env (str): short name or gymnasium id of a MuJoCo env (its model is loaded).

    Keyword Args:
        width, height (int): image size in pixels.
        true_rgba, ghost_rgba (4 floats): colours of the true body and of the ghost.
        shadow_size (int): shadow map size (smaller is faster in software GL).

    Raises:
        RenderUnavailableError: when no OpenGL context can be created (message says how to fix).

    Examples:
        >>> from torchrl_defog.eval.render import GhostRenderer, render_unavailable_reason
        >>> if render_unavailable_reason() is None:
        ...     with GhostRenderer("hopper", width=32, height=24) as r:
        ...         image = r.render(r.model.qpos0, ghost_qpos=r.model.qpos0)
        ...     print(image.shape, image.dtype)
        ... else:
        ...     print((24, 32, 3), "uint8")
        (24, 32, 3) uint8
    """

    def __init__(
        self,
        env: str,
        *,
        width: int = 320,
        height: int = 240,
        true_rgba: Sequence[float] = TRUE_RGBA,
        ghost_rgba: Sequence[float] = GHOST_RGBA,
        shadow_size: int = 1024,
    ):
        import gymnasium as gym

        from ..datasets.registry import env_entry

        spec = env_entry(env)
        if int(width) < 1 or int(height) < 1:
            raise ValueError(f"width and height must be positive, got {width}x{height}")
        try:
            import mujoco
        except ImportError as err:  # pragma: no cover - mujoco is a dependency
            raise RenderUnavailableError(f"mujoco is not importable: {err}") from None
        self._mj = mujoco
        genv = gym.make(spec.env_id)
        try:
            self.model = genv.unwrapped.model  # the env's own model (its sizes / colours)
        finally:
            genv.close()
        self.model.vis.quality.shadowsize = int(shadow_size)
        self.model.vis.global_.offwidth = max(int(self.model.vis.global_.offwidth), int(width))
        self.model.vis.global_.offheight = max(int(self.model.vis.global_.offheight), int(height))
        self.width, self.height = int(width), int(height)
        self.true_rgba = np.asarray(true_rgba, dtype=np.float32)
        self.ghost_rgba = np.asarray(ghost_rgba, dtype=np.float32)
        self._data = mujoco.MjData(self.model)
        self._ghost = mujoco.MjData(self.model)
        _headless_gl_fallback()
        try:
            self._renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
        except Exception as err:  # GL errors come as ImportError, RuntimeError, mujoco.FatalError, ...
            backend = os.environ.get("MUJOCO_GL", "(unset: glfw, needs a display)")
            raise RenderUnavailableError(
                f"no OpenGL context for MuJoCo (MUJOCO_GL={backend}): {type(err).__name__}: {err}; {_GL_HELP}"
            ) from None
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self._camera.trackbodyid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "torso")
        if self._camera.trackbodyid < 0:
            self._camera.trackbodyid = 1
        self._camera.distance, self._camera.elevation = _CAMERAS.get(spec.name, (4.0, -10.0))
        self._camera.azimuth = 90.0
        self._option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()

    def _set(self, data, qpos, qvel) -> None:
        data.qpos[:] = np.asarray(qpos, dtype=np.float64)
        if qvel is not None:
            data.qvel[:] = np.asarray(qvel, dtype=np.float64)
        self._mj.mj_forward(self.model, data)

    def render(self, qpos, qvel=None, *, ghost_qpos=None, ghost_qvel=None) -> np.ndarray:
        """An ``[height, width, 3]`` uint8 image of state ``qpos`` (and the ghost, if given)."""
        mujoco = self._mj
        self._set(self._data, qpos, qvel)
        scene = self._renderer.scene
        self._renderer.update_scene(self._data, camera=self._camera)
        dynamic = int(mujoco.mjtCatBit.mjCAT_DYNAMIC)
        n0 = scene.ngeom
        for i in range(n0):
            if scene.geoms[i].category == dynamic:
                scene.geoms[i].rgba[:] = self.true_rgba
        if ghost_qpos is not None:
            self._set(self._ghost, ghost_qpos, ghost_qvel)
            mujoco.mjv_addGeoms(self.model, self._ghost, self._option, self._perturb, dynamic, scene)
            for i in range(n0, scene.ngeom):
                scene.geoms[i].rgba[:] = self.ghost_rgba
        return self._renderer.render()

    def close(self) -> None:
        r = self.__dict__.pop("_renderer", None)
        if r is not None:
            r.close()

    def __enter__(self) -> "GhostRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


def caption_lines(record: RolloutRecord, t: int) -> List[str]:
    """The caption of frame ``t``: step, drop span, dropped / delivered, return so far, and how
    far the body moved forward since the last delivered frame (the ghost's lag).

    Examples:
        >>> import numpy as np
        >>> rec = RolloutRecord("hopper", "Hopper-v5", "BernoulliDrop(p=0.9)", 0.9,
        ...     true_qpos=np.array([[0.0] * 6, [0.5] + [0.0] * 5]), true_qvel=np.zeros((2, 6)),
        ...     observation=np.zeros((2, 11)), held_x=np.array([0.0, 0.0]),
        ...     dropped=np.array([False, True]), drop_span=np.array([0, 1]), reward=np.array([0.0, 1.5]))
        >>> caption_lines(rec, 1)
        ['step 1/1  drop rate 0.9', 'DROPPED  span k=1', 'return 1.5  x +0.50 m since seen']
    """
    state = f"DROPPED  span k={int(record.drop_span[t])}" if record.dropped[t] else "delivered  span k=0"
    if record.drop_rate >= 1.0 and t > 0:
        state = f"blind  k={int(record.drop_span[t])}"
    return [
        f"step {t}/{record.steps}  drop rate {record.drop_rate:g}",
        state,
        f"return {record.returns[t]:.1f}  x {record.forward_since_delivered()[t]:+.2f} m since seen",
    ]


def _font(size: int):
    _, _, ImageFont = _require_pillow()
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow < 10.1 or no FreeType: the bitmap font
        return ImageFont.load_default()


def _caption_geometry(height: int, n_lines: int, font_size: Optional[int]) -> Tuple[int, int]:
    size = font_size or max(7, min(14, height // 14))
    band = n_lines * (size + 2) + 4
    return size, band


def render_frames(
    record: RolloutRecord,
    *,
    width: int = 320,
    height: int = 240,
    indices: Optional[Sequence[int]] = None,
    captions: bool = True,
    font_size: Optional[int] = None,
    renderer: Optional[GhostRenderer] = None,
    ghost_when_delivered: bool = False,
) -> List[np.ndarray]:
    """Images ``[height, width, 3]`` (uint8) of the frames ``indices`` (default: all) of ``record``.

    The ghost is drawn where the frame is stale (drop span > 0); at delivered frames it would
    coincide with the true body (``ghost_when_delivered=True`` draws it anyway).

    With ``captions`` the bottom of each image is a white band with :func:`caption_lines`
    (the scene fills the rest), so the output size is exactly ``height x width``.
    """
    Image, ImageDraw, _ = _require_pillow()
    idx = list(range(len(record))) if indices is None else [int(i) for i in indices]
    for i in idx:
        if not 0 <= i < len(record):
            raise IndexError(f"frame index {i} out of range for a record of {len(record)} frames")
    n_lines = len(caption_lines(record, 0))
    size, band = _caption_geometry(height, n_lines, font_size) if captions else (0, 0)
    scene_h = height - band
    if scene_h < 8:
        raise ValueError(f"height {height} leaves no room for the scene under a {band}px caption; use captions=False or a larger height")
    own = renderer is None
    if own:
        renderer = GhostRenderer(record.env, width=width, height=scene_h)
    font = _font(size) if captions else None
    out = []
    try:
        for t in idx:
            gq, gv = record.ghost(t) if (ghost_when_delivered or record.drop_span[t] > 0) else (None, None)
            img = renderer.render(record.true_qpos[t], record.true_qvel[t], ghost_qpos=gq, ghost_qvel=gv)
            if captions:
                canvas = Image.new("RGB", (width, height), (255, 255, 255))
                canvas.paste(Image.fromarray(img), (0, 0))
                draw = ImageDraw.Draw(canvas)
                for j, line in enumerate(caption_lines(record, t)):
                    color = (200, 60, 0) if (j == 1 and record.dropped[t]) else (20, 20, 20)
                    draw.text((3, scene_h + 2 + j * (size + 2)), line, fill=color, font=font)
                img = np.asarray(canvas)
            out.append(img)
    finally:
        if own:
            renderer.close()
    return out


# -- files ----------------------------------------------------------------------------------------
def _mp4_writer(path: Path, fps: float):
    """An imageio writer for MP4, or ``None`` (with the reason) when no encoder is installed."""
    try:
        import imageio.v2 as iio
    except ImportError as err:
        return None, f"imageio is not installed ({err}); pip install 'torchrl_defog[render]'"
    try:
        import imageio_ffmpeg  # noqa: F401

        return iio.get_writer(str(path), fps=fps, codec="libx264", macro_block_size=2, quality=7), None
    except ImportError:
        pass
    try:
        import av  # noqa: F401
        import imageio.v3 as iio3

        return ("pyav", iio3), None
    except ImportError:
        return None, "no MP4 encoder (pip install imageio-ffmpeg, or av)"


def save_video(frames: Sequence[np.ndarray], path: Union[str, Path], *, fps: float = 20.0) -> Path:
    """Write ``frames`` to ``path``: MP4 for ``.mp4`` when an encoder is installed, else a GIF
    next to it (``run.mp4`` -> ``run.gif``, with a message on stderr). Returns the path written."""
    Image, _, _ = _require_pillow()
    if not frames:
        raise ValueError("save_video: no frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = path.suffix.lower()
    if suffix in (".mp4", ".mov", ".mkv", ".webm"):
        # yuv420p needs even sizes
        h, w = frames[0].shape[:2]
        even = [f[: h - h % 2, : w - w % 2] for f in frames]
        writer, why = _mp4_writer(path, fps)
        if writer is not None:
            if isinstance(writer, tuple):  # pyav through imageio v3
                writer[1].imwrite(str(path), np.stack(even), plugin="pyav", codec="libx264", fps=fps)
            else:
                with writer:
                    for f in even:
                        writer.append_data(f)
            return path
        gif = path.with_suffix(".gif")
        print(f"defog render: {why}: writing a GIF instead: {gif}", file=sys.stderr)
        path = gif
    elif suffix != ".gif":
        raise ValueError(f"save_video: unsupported extension {path.suffix!r} (expected .mp4 or .gif)")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=max(20, int(round(1000.0 / fps))),
        loop=0, disposal=1, optimize=False,
    )
    return path


def strip_indices(n_frames: int, n: int, window: Optional[Tuple[int, int]] = None) -> List[int]:
    """``n`` evenly spaced frame indices in ``[start, stop)`` (default: the whole record).

    Examples:
        >>> strip_indices(201, 5)
        [0, 50, 100, 150, 200]
        >>> strip_indices(201, 4, window=(40, 44))
        [40, 41, 42, 43]
    """
    start, stop = (0, n_frames) if window is None else (int(window[0]), int(window[1]))
    stop = min(stop, n_frames)
    if not 0 <= start < stop:
        raise ValueError(f"strip window {window!r} is empty for a record of {n_frames} frames")
    n = int(n)
    if n < 1:
        raise ValueError(f"strip needs n >= 1 frames, got {n}")
    if n == 1:
        return [start]
    return sorted({int(round(x)) for x in np.linspace(start, stop - 1, n)})


def save_strip(frames: Sequence[np.ndarray], path: Union[str, Path], *, gap: int = 2, title: Optional[str] = None) -> Path:
    """Write ``frames`` side by side (``gap`` white pixels between them) as one PNG.

    The image is ``len(frames) * w + (len(frames) - 1) * gap`` wide and ``h`` high, plus a title
    line on top when ``title`` is given."""
    Image, ImageDraw, _ = _require_pillow()
    if not frames:
        raise ValueError("save_strip: no frames")
    h, w = frames[0].shape[:2]
    n = len(frames)
    title_h = 0
    font = None
    if title:
        size = max(8, min(14, h // 12))
        font = _font(size)
        title_h = size + 6
    canvas = Image.new("RGB", (n * w + (n - 1) * gap, h + title_h), (255, 255, 255))
    for i, f in enumerate(frames):
        canvas.paste(Image.fromarray(f), (i * (w + gap), title_h))
    if title:
        ImageDraw.Draw(canvas).text((3, 2), title, fill=(20, 20, 20), font=font)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path, optimize=True)
    return path


# -- one call -------------------------------------------------------------------------------------
@dataclass
class RenderResult:
    """What :func:`render_checkpoint` wrote, with timings (seconds) and the record."""

    record: RolloutRecord
    video: Optional[Path] = None
    strip: Optional[Path] = None
    frames: int = 0
    timing: dict = field(default_factory=dict)


def render_checkpoint(
    checkpoint: Union[str, Path],
    out: Optional[Union[str, Path]] = "run.mp4",
    *,
    env: Optional[str] = None,
    drop_rate: float = 0.9,
    process=None,
    steps: int = 200,
    seed: int = 0,
    episode: int = 0,
    target_return: Optional[float] = None,
    width: int = 320,
    height: int = 240,
    fps: Optional[float] = None,
    strip: Optional[int] = None,
    strip_out: Optional[Union[str, Path]] = None,
    strip_window: Optional[Tuple[int, int]] = None,
    strip_size: Optional[Tuple[int, int]] = None,
    captions: bool = True,
) -> RenderResult:
    """Load ``checkpoint``, record one episode under frame dropping, write the video / strip.

    Args:
        checkpoint: a ``final.pt`` / ``main.pt`` of ``defog train``.
        out: video path (``.mp4`` or ``.gif``; MP4 falls back to GIF), or ``None`` for no video.
        env: must match the checkpoint's env when given (default: the checkpoint's).
        strip: write a PNG strip of this many evenly spaced frames (``strip_window=(a, b)``:
            evenly spaced within frames ``a..b-1``) to ``strip_out`` (default: ``out`` with
            ``_strip.png``), at ``strip_size=(width, height)`` per frame (default: the video's).
        fps: video frame rate (default: real time, at most 30).
    """
    from ..datasets.registry import env_entry
    from ..trainers.recipe import load_agent

    _require_pillow()
    if out is None and not strip:
        raise ValueError("render_checkpoint: nothing to write (out=None and no strip)")
    agent = load_agent(checkpoint)
    ck_env = env_entry(agent.cfg.env).name
    if env is not None and env_entry(env).name != ck_env:
        raise ValueError(f"--env {env!r} does not match the checkpoint's env {ck_env!r} ({checkpoint})")
    record = record_rollout(
        agent.inference, ck_env, drop_rate=drop_rate, process=process, steps=steps, seed=seed,
        episode=episode, target_return=float(target_return or agent.cfg.target_return),
    )
    result = RenderResult(record=record, timing=dict(record.timing))
    if out is not None:
        t0 = time.perf_counter()
        frames = render_frames(record, width=width, height=height, captions=captions)
        rate = fps or min(30.0, round(1.0 / record.dt))
        result.video = save_video(frames, out, fps=rate)
        result.frames = len(frames)
        result.timing["video_s"] = time.perf_counter() - t0
    if strip:
        t0 = time.perf_counter()
        sw, sh = strip_size or (width, height)
        idx = strip_indices(len(record), strip, strip_window)
        imgs = render_frames(record, width=sw, height=sh, indices=idx, captions=captions)
        if strip_out is None:
            base = Path(out) if out is not None else Path(f"{ck_env}_drop{record.drop_rate:g}")
            strip_out = base.with_name(base.stem + "_strip.png")
        title = (
            f"{agent.name} {ck_env}, drop rate {record.drop_rate:g}: solid = true state, "
            "orange ghost = observed (last delivered) state"
        )
        result.strip = save_strip(imgs, strip_out, title=title if sw * len(imgs) >= 400 else None)
        result.timing["strip_s"] = time.perf_counter() - t0
    return result
