"""The entry point: load a checkpoint, record one episode, write the video and / or the strip."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Tuple, Union

from .captions import render_frames
from .encode import save_strip, save_video, strip_indices
from .gl import _require_pillow
from .record import RolloutRecord, record_rollout

__all__ = ["RenderResult", "render_checkpoint"]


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
    strip_columns: Optional[int] = None,
    captions: bool = True,
) -> RenderResult:
    """Load ``checkpoint``, record one episode under frame dropping, write the video / strip.

    Args:
        checkpoint: a ``final.pt`` / ``main.pt`` of ``defog train``.
        out: video path (``.mp4`` or ``.gif``; MP4 falls back to GIF), or ``None`` for no video.
        env: must match the checkpoint's env when given (default: the checkpoint's).
        strip: write a PNG strip of this many evenly spaced frames (``strip_window=(a, b)``:
            evenly spaced within frames ``a..b-1``) to ``strip_out`` (default: ``out`` with
            ``_strip.png``), at ``strip_size=(width, height)`` per frame (default: the video's),
            in rows of ``strip_columns`` frames (default: one row).
        fps: video frame rate (default: real time, at most 30).
    """
    from ...families import family_for
    from ...agents import load_agent

    _require_pillow()
    if out is None and not strip:
        raise ValueError("render_checkpoint: nothing to write (out=None and no strip)")
    agent = load_agent(checkpoint)
    family = family_for(agent.cfg.env)
    if not family.supports_render:
        raise ValueError(f"{checkpoint}: rendering draws MuJoCo bodies; {family.name} env {agent.cfg.env!r} "
                         "cannot be rendered")
    ck_env = family.env_entry(agent.cfg.env).name
    if env is not None and family_for(env).env_entry(env).name != ck_env:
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
        row = min(strip_columns or len(imgs), len(imgs))
        result.strip = save_strip(imgs, strip_out, title=title if sw * row >= 400 else None,
                                  columns=strip_columns)
        result.timing["strip_s"] = time.perf_counter() - t0
    return result
