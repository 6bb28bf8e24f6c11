"""A/B of the DeFog training step: the GPT-2 trunk (``modules/_gpt2.py`` and ``_dropout.py``) of
a git revision against the working tree's, in one process, alternating short blocks.

The step is ``bench_model.py``'s ``defog_fused`` (DeFogActor + TorchRL's DTLoss, clip, fused
AdamW); only the trunk function the model calls is swapped, so everything else is shared. Prints
both medians, their ratio and the median of the per-pair ratios (steadier on a drifting machine).

    python benchmarks/bench_trunk_ab.py --rev 0153a08 [--config small] [--rounds 30] [--threads 2]
"""
from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import bench_model as bm  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def trunk_at(rev: str):
    """``gpt2_trunk`` of revision ``rev``, loaded next to the installed package's modules."""
    tmp = Path(tempfile.mkdtemp(prefix="trunk_ab_"))
    for name in ("_dropout", "_gpt2"):
        src = subprocess.run(["git", "show", f"{rev}:src/torchrl_defog/modules/{name}.py"], cwd=ROOT,
                             check=True, capture_output=True, text=True).stdout
        (tmp / f"{name}_ab.py").write_text(src.replace("from ._dropout import", "from ._dropout_ab import"))
    mods = {}
    for name in ("_dropout_ab", "_gpt2_ab"):
        spec = importlib.util.spec_from_file_location(f"torchrl_defog.modules.{name}", tmp / f"{name}.py")
        mods[name] = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mods[name]
        spec.loader.exec_module(mods[name])
    return mods["_gpt2_ab"].gpt2_trunk


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rev", required=True, help="the git revision to compare against (e.g. HEAD~1)")
    p.add_argument("--config", default="small", choices=list(bm.CONFIGS))
    p.add_argument("--rounds", type=int, default=30)
    p.add_argument("--steps", type=int, default=2, help="steps per timed block")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    from machine import describe
    from torchrl_defog.modules import transformer as tr

    print(describe(args.threads), flush=True)
    impl = {args.rev: trunk_at(args.rev), "working tree": tr.gpt2_trunk}
    cfg = bm.CONFIGS[args.config]
    td = bm.batch(cfg["batch"])
    torch.manual_seed(0)
    step = bm.make_variant("defog_fused", cfg)
    times = {k: [] for k in impl}
    for k in impl:  # warm-up
        tr.gpt2_trunk = impl[k]
        for _ in range(3):
            step(td)
    for r in range(args.rounds):
        for k in (list(impl) if r % 2 == 0 else list(impl)[::-1]):
            tr.gpt2_trunk = impl[k]
            t0 = time.perf_counter()
            for _ in range(args.steps):
                step(td)
            times[k].append((time.perf_counter() - t0) / args.steps * 1e3)
    old, new = times[args.rev], times["working tree"]
    for k, v in times.items():
        print(f"  {k:14s} median {statistics.median(v):7.1f} ms/step  min {min(v):7.1f}")
    print(f"  {args.rev} / working tree: {statistics.median(old) / statistics.median(new):.3f}x (medians), "
          f"{statistics.median(a / b for a, b in zip(old, new)):.3f}x (median of pairs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
