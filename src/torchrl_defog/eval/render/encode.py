"""Encoders: MP4 (imageio ffmpeg / pyav) or GIF videos, and PNG strips of evenly spaced frames."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from .captions import _font
from .gl import _require_pillow

__all__ = ["save_video", "save_strip", "strip_indices"]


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


def save_strip(frames: Sequence[np.ndarray], path: Union[str, Path], *, gap: int = 2, title: Optional[str] = None,
               columns: Optional[int] = None) -> Path:
    """Write ``frames`` side by side (``gap`` white pixels between them) as one PNG.

    With ``columns``, the frames fill rows of that many, left to right and top to bottom, so a
    long strip stays legible on a page (8 frames as 2 rows of 4 are shown at twice the size of one
    row of 8). The image is ``c * w + (c - 1) * gap`` wide (``c``: the frames in a row) and
    ``r * h + (r - 1) * gap`` high for ``r`` rows, plus a title line on top when ``title`` is
    given."""
    Image, ImageDraw, _ = _require_pillow()
    if not frames:
        raise ValueError("save_strip: no frames")
    if columns is not None and int(columns) < 1:
        raise ValueError(f"save_strip: columns must be >= 1, got {columns!r}")
    h, w = frames[0].shape[:2]
    n = len(frames)
    cols = n if columns is None else min(int(columns), n)
    rows = -(-n // cols)
    title_h = 0
    font = None
    if title:
        size = max(8, min(14, h // 12))
        font = _font(size)
        title_h = size + 6
    canvas = Image.new("RGB", (cols * w + (cols - 1) * gap, rows * h + (rows - 1) * gap + title_h),
                       (255, 255, 255))
    for i, f in enumerate(frames):
        canvas.paste(Image.fromarray(f), ((i % cols) * (w + gap), title_h + (i // cols) * (h + gap)))
    if title:
        ImageDraw.Draw(canvas).text((3, 2), title, fill=(20, 20, 20), font=font)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path, optimize=True)
    return path
