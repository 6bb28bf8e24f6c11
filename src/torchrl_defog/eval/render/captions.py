"""Captioned frames: the caption band (step, drop span, return, lag) and the fonts it is drawn with."""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from .gl import _require_pillow
from .record import RolloutRecord
from .scene import GhostRenderer

__all__ = ["caption_lines", "render_frames"]


def caption_lines(record: RolloutRecord, t: int) -> List[str]:
    """The caption of frame ``t``: step, drop span, dropped / delivered, return so far, and how
    far the body moved forward since the last delivered frame (the ghost's lag).

    Examples:
        >>> import numpy as np
        >>> rec = RolloutRecord("hopper", "Hopper-v5", "BernoulliDrop(p=0.9)", 0.9,
        ...     true_qpos=np.array([[0.0] * 6, [0.5] + [0.0] * 5]), true_qvel=np.zeros((2, 6)),
        ...     observation=np.zeros((2, 11)), held_x=np.array([0.0, 0.0]),
        ...     dropped=np.array([False, True]), drop_span=np.array([0, 1]),
        ...     reward=np.array([0.0, 1.5]))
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
