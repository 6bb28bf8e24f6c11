"""The ghost MuJoCo scene: the true body solid, the observed one as a translucent tinted ghost."""
from __future__ import annotations

import os
from typing import Optional, Sequence

import numpy as np

from .gl import _GL_HELP, RenderUnavailableError, _headless_gl_fallback, _require_pillow

__all__ = ["GhostRenderer", "render_unavailable_reason", "TRUE_RGBA", "GHOST_RGBA"]

# true body: the paper's purple-blue; observed ghost: translucent orange
TRUE_RGBA = (0.42, 0.36, 0.86, 1.0)
GHOST_RGBA = (1.0, 0.55, 0.1, 0.45)

# camera per env: distance, elevation (the camera tracks the true torso, side view)
_CAMERAS = {
    "hopper": (3.0, -12.0),
    "walker2d": (3.5, -12.0),
    "halfcheetah": (3.4, -12.0),
}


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

        from ...families import family_for

        spec = family_for(env).env_entry(env)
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
