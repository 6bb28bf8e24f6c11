"""``defog render``: a rollout video with the observed (stale) state as a ghost beside the true one."""
from __future__ import annotations

import argparse
import sys

HELP = "render a rollout under frame dropping: true state + translucent observed state (MP4/GIF, PNG strip)"


def _window(text: str):
    a, sep, b = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected START:STOP, got {text!r}")
    return int(a), int(b)


def _size(text: str):
    w, sep, h = text.lower().partition("x")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}")
    return int(w), int(h)


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..configs import RunConfig, field_docs

    p.add_argument("checkpoint", help="a final.pt / main.pt of `defog train`")
    p.add_argument("--env", default=None, help="env name (must match the checkpoint's; default: the checkpoint's)")
    p.add_argument("--drop-rate", type=float, default=0.9, help="Bernoulli drop rate (1.0: blind after frame 0)")
    p.add_argument("--markov", default=None, metavar="P_DD",
                   help="Markov drops with this p_drop_to_drop (stationary rate = --drop-rate; default: Bernoulli drops)")
    p.add_argument("--steps", type=int, default=200, help="env steps (frames = steps + 1, fewer if the episode ends)")
    p.add_argument("--seed", type=int, default=0, help="as `defog eval --seed`")
    p.add_argument("--episode", type=int, default=0, help="which episode of `defog eval` to show")
    p.add_argument("--target-return", type=float, default=None, help="default: the checkpoint's")
    p.add_argument("--out", default="run.mp4", help="video (.mp4, or .gif; MP4 without an encoder writes a GIF)")
    p.add_argument("--no-video", action="store_true", help="only write the strip")
    p.add_argument("--size", type=_size, default=(320, 240), metavar="WxH", help="video frame size (default: 320x240)")
    p.add_argument("--fps", type=float, default=None, help="default: real time, at most 30")
    p.add_argument("--strip", type=int, default=None, metavar="N", help="also write a PNG strip of N evenly spaced frames (default: no strip)")
    p.add_argument("--strip-out", default=None, help="strip path (default: <out>_strip.png)")
    p.add_argument("--strip-window", type=_window, default=None, metavar="START:STOP",
                   help="take the strip's frames from frames START..STOP-1 (e.g. consecutive frames; default: "
                        "the whole episode)")
    p.add_argument("--strip-size", type=_size, default=None, metavar="WxH", help="strip frame size (default: --size)")
    p.add_argument("--strip-columns", type=int, default=None, metavar="C",
                   help="lay the strip's frames out in rows of C (default: one row), e.g. 4 for 8 frames")
    p.add_argument("--no-captions", action="store_true", help="no caption band (step, drop span, dropped or delivered, return) under the frames")
    p.add_argument("--num-threads", type=int, default=RunConfig.num_threads, metavar="N",
                   help=field_docs()["num_threads"])


def run(args: argparse.Namespace) -> int:
    from ..devices import set_num_threads
    from .render import RenderUnavailableError, render_checkpoint

    process = None
    try:
        set_num_threads(args.num_threads)
        if args.markov is not None:
            from .eval_cmd import markov_with_rate

            process = markov_with_rate(args.drop_rate, float(args.markov))
        if args.no_video and not args.strip:
            raise ValueError("--no-video needs --strip N")
        width, height = args.size
        res = render_checkpoint(
            args.checkpoint, None if args.no_video else args.out, env=args.env, drop_rate=args.drop_rate,
            process=process, steps=args.steps, seed=args.seed, episode=args.episode,
            target_return=args.target_return, width=width, height=height, fps=args.fps,
            strip=args.strip, strip_out=args.strip_out, strip_window=args.strip_window,
            strip_size=args.strip_size, strip_columns=args.strip_columns, captions=not args.no_captions,
        )
    except RenderUnavailableError as err:
        print(f"defog render: rendering unavailable: {err}", file=sys.stderr)
        return 3
    except (ValueError, FileNotFoundError, IndexError) as err:
        print(f"defog render: error: {err}", file=sys.stderr)
        return 2
    rec = res.record
    t = res.timing
    print(
        f"{rec.env} episode {rec.episode} (seed {rec.seed}), {rec.drop}: {rec.steps} steps"
        f"{' (episode ended)' if rec.done else ''}, {int(rec.dropped.sum())} frames dropped, "
        f"return {rec.returns[-1]:.1f}; rollout {t.get('record_s', 0):.1f} s"
    )
    if rec.drop_rate >= 1.0:
        b = rec.blind_summary()
        print(
            f"blind since frame {b['blind_since']}: moved {b['forward_m']:+.2f} m forward in {b['blind_steps']} "
            f"steps; furthest at step {b['furthest_step']} ({b['furthest_m']:+.2f} m)"
        )
    if res.video is not None:
        print(f"video: {res.video} ({res.frames} frames, rendered in {t['video_s']:.1f} s)")
    if res.strip is not None:
        print(f"strip: {res.strip} (rendered in {t['strip_s']:.1f} s)")
    return 0
