"""``defog export CKPT --out policy.pt2``: write a policy file that torch alone runs."""
from __future__ import annotations

HELP = "export a checkpoint's policy as one torch.export file (one step in, one action out)"


def add_arguments(p) -> None:
    p.add_argument("checkpoint", help="training checkpoint (final.pt, main.pt, ...)")
    p.add_argument("--out", required=True, help="output file (e.g. policy.pt2)")
    p.add_argument("--batch-size", type=int, default=1, help="number of robots the file steps at once (fixed)")
    p.add_argument("--format", choices=("program", "aoti", "torchscript"), default="program",
                   help="program: torch.export (portable); aoti: AOTInductor, compiled for this CPU "
                        "(fastest, needs a C++ compiler); torchscript: torch.jit.trace")
    p.add_argument("--predictor", default=None, metavar="PATH",
                   help="a dynamics model (dynamics.pt from `defog dynamics`) put in the file: lost frames are "
                        "predicted from the last estimate, late ones rolled forward through the actions sent since (default: none, frames held)")
    p.add_argument("--zero-span", action="store_true",
                   help="with --predictor: feed drop span 0 with a predicted frame")


def run(args) -> int:
    from ..errors import CheckpointError
    from .export import export_policy

    try:
        meta = export_policy(args.checkpoint, args.out, batch_size=args.batch_size, format=args.format,
                             predictor=args.predictor, zero_span=args.zero_span)
    except (ValueError, FileNotFoundError) as err:
        if isinstance(err, CheckpointError):
            raise
        import sys

        print(f"defog export: error: {err}", file=sys.stderr)
        return 2
    pred = meta["predictor"]
    fill = "" if pred is None else (f", predictor {pred['depth']}x{pred['hidden']}"
                                    f"{' (span 0)' if pred['zero_span'] else ''}")
    print(f"wrote {args.out} ({meta['format']}, {meta['batch_size']} robot(s), obs {meta['obs_dim']}, "
          f"action {meta['act_dim']}, K {meta['context_len']}, env {meta['env']}{fill})")
    return 0
