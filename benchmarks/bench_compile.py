"""Does ``torch.compile`` pay for the DeFog training step on this CPU? Eager against four ways of
compiling it, in one run, alternating order, several repeats (medians), compile time apart.

Variants (DeFogActor + TorchRL ``DTLoss``, fused AdamW in eager, clip 0.25, random data):

- ``eager``: the trainer's eager step;
- ``actor``: ``compile=True`` as the trainer did it (the actor network's forward compiled);
- ``loss``: the loss module's forward compiled (AOTAutograd compiles its backward too);
- ``loss_opt``: ``loss`` plus the clip + AdamW step compiled (a compiled optimiser; the learning
  rate is a tensor so the warm-up schedule does not recompile it);
- ``full``: the whole step (forward, backward, clip, optimiser) in one ``torch.compile`` with
  compiled autograd.

For each variant it prints the compile time (first two calls), the step time, the ratio to
eager, and what dynamo did (graphs, graph breaks, recompiles). Sizes: ``small`` (128/3/1, batch
64, K 20: the issue's reference) and ``base`` (the ``base`` presets: 64/2/1, batch 64, K 20).

    python benchmarks/bench_compile.py [--configs small base] [--repeats 5] [--steps 10] [--threads 2]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from bench_model import batch  # noqa: E402  (random DT batches, shared with bench_model)
from machine import describe  # noqa: E402

OBS, ACT, K = 11, 3, 20
CONFIGS = {
    "small": dict(n_embd=128, n_layer=3, n_head=1, batch=64),
    "base": dict(n_embd=64, n_layer=2, n_head=1, batch=64),
}
VARIANTS = ("eager", "actor", "loss", "loss_opt", "full")


def build(cfg, variant):
    from torchrl.objectives import DTLoss

    from torchrl_defog.modules import DeFogActor, make_defog_policy

    torch.manual_seed(0)
    tcfg = DeFogActor.default_config()
    tcfg.n_embd, tcfg.n_layer, tcfg.n_head, tcfg.n_inner = cfg["n_embd"], cfg["n_layer"], cfg["n_head"], 4 * cfg["n_embd"]
    net = DeFogActor(OBS, ACT, tcfg, max_drop_span=64)
    policy = make_defog_policy(net, distribution_kwargs=dict(safe_tanh=False))
    loss = DTLoss(policy, loss_function="l2")
    params = [p for p in loss.parameters() if p.requires_grad]
    compiled_opt = variant in ("loss_opt", "full")
    lr = torch.tensor(1e-3) if compiled_opt else 1e-3
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-3, fused=not compiled_opt,
                            foreach=False if compiled_opt else None)

    def total(out):
        return sum(v for k, v in out.items() if k.startswith("loss"))

    if variant == "actor":
        net.compile(dynamic=False)
    forward = torch.compile(loss, dynamic=False) if variant in ("loss", "loss_opt") else loss

    def opt_step():
        torch.nn.utils.clip_grad_norm_(params, 0.25)
        opt.step()

    if variant == "loss_opt":
        opt_step = torch.compile(opt_step, dynamic=False)

    def step(td):
        out = total(forward(td))
        opt.zero_grad(set_to_none=True)
        out.backward()
        opt_step()
        return out.detach()

    if variant == "full":
        compiled = torch.compile(step, dynamic=False)

        def full_step(td):
            with torch._dynamo.config.patch(compiled_autograd=True):
                return compiled(td)

        return full_step
    return step


def run(config, variants, repeats, steps):
    from torch._dynamo.utils import counters

    cfg = CONFIGS[config]
    td = batch(cfg["batch"])
    fns, compile_s, dyn = {}, {}, {}
    torch._dynamo.reset()
    torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 64)
    for v in variants:  # (no reset between variants: it would drop the earlier ones' compiled code)
        counters.clear()
        fns[v] = build(cfg, v)
        t0 = time.perf_counter()
        try:
            fns[v](td)
            fns[v](td)
        except Exception as err:  # noqa: BLE001 - a variant that does not compile is a result
            print(f"  {v}: failed to compile ({type(err).__name__}: {str(err).splitlines()[0][:200]})")
            fns.pop(v)
            continue
        compile_s[v] = time.perf_counter() - t0
        dyn[v] = (sum(counters["stats"].get(k, 0) for k in ("unique_graphs",)),
                  sum(counters["graph_break"].values()), counters["stats"].get("calls_captured", 0))
    times = {v: [] for v in fns}
    for r in range(repeats):
        for v in (list(fns) if r % 2 == 0 else list(fns)[::-1]):
            t0 = time.perf_counter()
            for _ in range(steps):
                fns[v](td)
            times[v].append((time.perf_counter() - t0) / steps)
    med = {v: statistics.median(t) for v, t in times.items()}
    print(f"\n[compile] config={config} ({cfg['n_embd']}/{cfg['n_layer']}/{cfg['n_head']}, batch {cfg['batch']}, "
          f"K {K}; {repeats} repeats x {steps} steps)")
    for v in fns:
        graphs, breaks, _ = dyn[v]
        print(f"  {v:9s} {med[v] * 1e3:8.1f} ms/step  {med['eager'] / med[v]:5.2f}x eager   compile+2 steps "
              f"{compile_s[v]:6.1f} s   graphs {graphs}, graph breaks {breaks}")
    return med, compile_s


def profile(config, variants, steps=3, top=12):
    """Where the step's time goes, per variant: the top ops by self CPU time (torch.profiler), so
    inductor's generated kernels and the extern GEMMs it calls are named."""
    from torch.profiler import ProfilerActivity
    from torch.profiler import profile as tprofile

    cfg = CONFIGS[config]
    td = batch(cfg["batch"])
    for v in variants:
        step = build(cfg, v)
        step(td)
        step(td)
        with tprofile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(steps):
                step(td)
        total = sum(e.self_cpu_time_total for e in prof.key_averages()) / steps / 1e3
        print(f"\n[profile] {config} {v}: {total:.1f} ms of op self time per step; top ops:")
        for e in sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)[:top]:
            print(f"    {e.self_cpu_time_total / steps / 1e3:8.2f} ms  {e.count // steps:4d}x  {e.key[:90]}")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    p.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--profile", action="store_true", help="also print each variant's top ops (torch.profiler)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    print(describe(args.threads), flush=True)
    variants = ["eager"] + [v for v in args.variants if v != "eager"]
    out = {c: run(c, variants, args.repeats, args.steps) for c in args.configs}
    if args.profile:
        for c in args.configs:
            profile(c, variants)
    return out


if __name__ == "__main__":
    main()
