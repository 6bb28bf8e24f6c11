"""GL backend selection (headless Linux: EGL, else OSMesa) and the render availability errors."""
from __future__ import annotations

import os
import sys
from typing import Optional

__all__ = ["RenderUnavailableError"]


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
