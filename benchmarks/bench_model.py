"""Training steps/s and batch-1 inference latency of the DeFog actors vs TorchRL's stock DT actors.

In one run, alternating order over several repeats (medians printed):

- training step = loss forward + backward + grad-norm clip (0.25) + AdamW, random data, for
  ``dt`` (TorchRL ``DTActor`` + ``DTLoss``), ``defog`` (``DeFogActor`` + ``DTLoss``, with drop
  spans), ``defog_hf`` (the same through HF's ``GPT2Model.forward``, ``fast_trunk=False``), ``defog_mask`` (the same, also
  feeding the padding mask as attention mask), ``odt`` (``OnlineDTActor`` + ``OnlineDTLoss``) and
  ``odefog`` (``OnlineDeFogActor`` + ``OnlineDTLoss``); configs ``small`` (hidden 128, 3 layers,
  1 head, K 20, batch 64) and ``paper`` (hidden 512, 4 layers, 4 heads, K 20, batch 256);
- batch-1 latency of one action from a 20-step context: TorchRL's
  ``DecisionTransformerInferenceWrapper`` on a ``[1, K]`` context (as ``CatFrames`` delivers it)
  vs ``DeFogInferenceWrapper`` on the per-step env tensordict (it keeps the context itself).

Wall-clock and process CPU time are both printed (CPU time is steadier on a shared machine).
Targets: ``defog`` >= 0.95x ``dt`` steps/s; DeFog inference latency <= TorchRL's wrapper.

    python benchmarks/bench_model.py [--quick] [--configs preset small paper] [--threads 2]
        [--variants dt defog defog_bf16 ...] [--device cuda] [--no-inference] [--rss report]

``--quick`` runs the small config only (the paper config takes ~7 s/step on 2 CPU cores in
fp32). Variants ``defog_fused`` (fused AdamW), ``defog_bf16``, ``defog_compile`` and
``defog_bf16_compile`` are the project's fast paths (OfflineTrainer ``precision`` /
``compile``); ``--rss report`` compares the peak RSS of 20 paper-size steps in fp32 and bf16.
"""
from __future__ import annotations

import argparse
import contextlib
import resource
import statistics
import subprocess
import sys
import time
import warnings

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import (
    DecisionTransformer,
    DecisionTransformerInferenceWrapper,
    DTActor,
    OnlineDTActor,
    ProbabilisticActor,
    TanhDelta,
    TanhNormal,
)
from torchrl.objectives import DTLoss, OnlineDTLoss

from torchrl_defog.modules import DeFogActor, DeFogInferenceWrapper, OnlineDeFogActor, make_defog_policy

OBS, ACT, K = 11, 3, 20
CONFIGS = {
    "preset": dict(n_embd=64, n_layer=2, n_head=1, n_inner=256, batch=32),  # the *-small presets
    "base": dict(n_embd=64, n_layer=2, n_head=1, n_inner=256, batch=64),  # the *-base presets (RESULTS.md)
    "small": dict(n_embd=128, n_layer=3, n_head=1, n_inner=512, batch=64),
    "paper": dict(n_embd=512, n_layer=4, n_head=4, n_inner=2048, batch=256),
}
# DeFog variants with the project's fast path: fused AdamW (make_optimizer's default), bf16
# autocast (OfflineTrainer precision="bf16"), torch.compile of the actor (compile=True)
FAST = {"defog_bf16": ("bf16", False), "defog_compile": ("fp32", True), "defog_bf16_compile": ("bf16", True)}
DEVICE = torch.device("cpu")  # --device


def sync():
    if DEVICE.type == "cuda":
        torch.cuda.synchronize(DEVICE)


def dt_config(cfg):
    return DecisionTransformer.DTConfig(
        n_embd=cfg["n_embd"], n_layer=cfg["n_layer"], n_head=cfg["n_head"], n_inner=cfg["n_inner"],
    )


def stock_policy(online: bool, cfg):
    net = (OnlineDTActor if online else DTActor)(OBS, ACT, transformer_config=dt_config(cfg))
    out = ["loc", "scale"] if online else ["param"]
    module = TensorDictModule(net, in_keys=["observation", "action", "return_to_go"], out_keys=out)
    one = torch.ones(())
    kwargs = (
        {"low": -one, "high": one, "tanh_loc": False, "upscale": 5 * one}
        if online else {"low": -1.0, "high": 1.0}
    )
    return ProbabilisticActor(
        module, in_keys=out, out_keys=["action"], distribution_class=TanhNormal if online else TanhDelta,
        distribution_kwargs=kwargs, cache_dist=False, return_log_prob=False,
    )


def defog_policy(online: bool, cfg, **kw):
    mask_key = kw.pop("mask_key", None)
    net = (OnlineDeFogActor if online else DeFogActor)(OBS, ACT, dt_config(cfg), **kw)
    return make_defog_policy(net, mask_key=mask_key)


def make_variant(name, cfg):
    online = name.startswith("o")
    if name in ("dt", "odt"):
        policy = stock_policy(online, cfg)
    elif name == "defog_hf":
        policy = defog_policy(False, cfg, fast_trunk=False)
    elif name == "defog_mask":
        policy = defog_policy(False, cfg, mask_key=("collector", "mask"))
    else:
        policy = defog_policy(online, cfg)
    policy.to(DEVICE)
    loss = (OnlineDTLoss(policy, target_entropy=-float(ACT)) if online else DTLoss(policy)).to(DEVICE)
    params = list(loss.parameters())
    precision, compiled = FAST.get(name, ("fp32", False))
    fast = name in FAST or name == "defog_fused"
    opt = torch.optim.AdamW(params, lr=1e-4, weight_decay=1e-3, fused=fast)
    if compiled:
        policy.module[0].module.compile(dynamic=False)
    ctx = (lambda: torch.autocast(DEVICE.type, dtype=torch.bfloat16)) if precision == "bf16" else contextlib.nullcontext

    def step(td):
        with ctx():
            out = loss(td)
        total = sum(v for k, v in out.items() if k.startswith("loss"))
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.25)
        opt.step()

    return step


def batch(b):
    mask = torch.ones(b, K, dtype=torch.bool)
    mask[: b // 4, K // 2:] = False  # some right-padded windows
    return TensorDict({
        "observation": torch.randn(b, K, OBS), "action": torch.rand(b, K, ACT) * 1.8 - 0.9,
        "return_to_go": torch.rand(b, K, 1) * 3000, "drop_span": torch.randint(0, 10, (b, K, 1)),
        "timestep": torch.arange(K).expand(b, K).unsqueeze(-1).clone(), ("collector", "mask"): mask,
    }, [b, K])


def bench_training(config, variants, repeats, steps):
    cfg = CONFIGS[config]
    td = batch(cfg["batch"]).to(DEVICE)
    fns = {}
    for v in variants:
        torch.manual_seed(0)
        fns[v] = make_variant(v, cfg)
        fns[v](td)  # warm-up
    floor_of = _floor_variant(variants) if DEVICE.type == "cpu" else None
    timed = list(variants)
    if floor_of is not None:  # the matmul floor is timed in the same alternation as the steps
        torch.manual_seed(0)
        fns["floor"] = gemm_replay(gemm_shapes(make_variant(floor_of, cfg), td))
        fns["floor"](td)
        timed.append("floor")
    times = {v: [] for v in timed}
    cpu = {v: [] for v in timed}
    for r in range(repeats):
        order = timed if r % 2 == 0 else timed[::-1]
        for v in order:
            sync()
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(steps):
                fns[v](td)
            sync()
            times[v].append((time.perf_counter() - t0) / steps)
            cpu[v].append((time.process_time() - c0) / steps)
    med = {v: statistics.median(t) for v, t in times.items()}
    cmed = {v: statistics.median(t) for v, t in cpu.items()}
    print(f"\n[train] config={config} batch={cfg['batch']} K={K} ({repeats} repeats x {steps} steps)")
    for v in variants:
        ref = "odt" if v.startswith("o") and "odt" in med else "dt"
        vs, cvs = ((f", {med[ref] / med[v]:.3f}x stock", f" ({cmed[ref] / cmed[v]:.3f}x stock)")
                   if ref in med else ("", ""))  # no stock variant in this run: no ratio
        print(f"  {v:12s} wall {med[v] * 1e3:8.1f} ms/step ({1 / med[v]:6.2f} steps/s{vs})   "
              f"cpu {cmed[v] * 1e3:8.1f} ms/step{cvs}")
    if floor_of is not None:
        paired = statistics.median(a / b for a, b in zip(times[floor_of], times["floor"]))
        print(f"  matmul floor: {fns['floor'].n} GEMMs ({fns['floor'].flops / 1e9:.1f} GFLOP, the step's own shapes "
              f"and strides) alone {med['floor'] * 1e3:.1f} ms ({fns['floor'].flops / med['floor'] / 1e9:.0f} GFLOP/s), "
              f"timed in the same alternation; {floor_of} step = {med[floor_of] / med['floor']:.2f}x the floor "
              f"(median of per-repeat ratios {paired:.2f}x)")
    return med


_GEMMS = ("mm", "addmm", "bmm", "baddbmm", "matmul", "linear")


def gemm_shapes(step, td):
    """The matrix products one training step runs (forward and backward), as
    ``(op, [(shape, stride) or value, ...])``, captured with a TorchDispatchMode (the ATen calls,
    after autograd)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    seen = []

    class Capture(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            name = func.overloadpacket.__name__
            if name in _GEMMS:
                seen.append((name, tuple((tuple(a.shape), a.stride()) if isinstance(a, torch.Tensor) else a
                                         for a in args)))
            return func(*args, **(kwargs or {}))

    with Capture():
        step(td)
    return seen


def gemm_replay(shapes):
    """A callable running the captured products once on random operands of the same shapes and
    strides (fp32, same threads): the step's matmul floor. ``.n`` and ``.flops`` describe it."""
    ops = []
    for name, args in shapes:
        tensors = []
        for a in args:
            if isinstance(a, tuple) and len(a) == 2 and isinstance(a[0], tuple):
                shape, stride = a
                size = 1 + sum((d - 1) * st for d, st in zip(shape, stride)) if all(shape) else 0
                tensors.append(torch.randn(size, device=DEVICE).as_strided(shape, stride))
            else:
                tensors.append(a)
        ops.append((getattr(torch.ops.aten, name).default, tensors))

    def replay(_td=None):
        for fn, args in ops:
            fn(*args)

    replay.n = len(ops)
    replay.flops = sum(2 * _flops(n, [a[0] if isinstance(a, tuple) and len(a) == 2 and isinstance(a[0], tuple)
                                      else a for a in args]) for n, args in shapes)
    return replay


def _floor_variant(variants):
    """The DeFog fp32 variant whose step is reported against its matmul floor, if any."""
    return "defog_fused" if "defog_fused" in variants else ("defog" if "defog" in variants else None)


def _flops(name, shapes):
    """Multiply-adds of one product (operands' shapes)."""
    import math

    ts = [s for s in shapes if isinstance(s, tuple)]
    if name == "addmm":
        ts = ts[1:]
    elif name == "baddbmm":
        ts = ts[1:]
    if len(ts) < 2:
        return 0
    a, b = ts[0], ts[1]
    return math.prod(a) * b[-1]


def bench_inference(config, repeats, calls):
    cfg = CONFIGS[config]
    torch.manual_seed(0)
    stock = DecisionTransformerInferenceWrapper(stock_policy(False, cfg), inference_context=K).eval()
    ours = DeFogInferenceWrapper(defog_policy(False, cfg), inference_context=K).eval()
    ctx = TensorDict({"observation": torch.randn(1, K, OBS), "action": torch.randn(1, K, ACT),
                      "return_to_go": torch.randn(1, K, 1)}, [1])
    t_counter = [0]

    def ours_step():
        t = t_counter[0]
        t_counter[0] += 1
        td = TensorDict({"observation": torch.randn(1, OBS), "return_to_go": torch.randn(1, 1),
                         "drop_span": torch.zeros(1, 1, dtype=torch.long),
                         "step_count": torch.full((1, 1), t)}, [1])
        return ours(td)

    def stock_step():
        return stock(ctx.clone())

    fns = {"torchrl_wrapper": stock_step, "defog_wrapper": ours_step}
    times = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    with torch.no_grad():
        for _ in range(K + 2):  # fill the DeFog context
            ours_step()
            stock_step()
        for r in range(repeats):
            for k in (fns if r % 2 == 0 else list(fns)[::-1]):
                t0, c0 = time.perf_counter(), time.process_time()
                for _ in range(calls):
                    fns[k]()
                times[k].append((time.perf_counter() - t0) / calls)
                cpu[k].append((time.process_time() - c0) / calls)
    med = {k: statistics.median(v) for k, v in times.items()}
    cmed = {k: statistics.median(v) for k, v in cpu.items()}
    print(f"\n[inference] config={config} batch 1, K={K} ({repeats} repeats x {calls} calls)")
    for k, v in med.items():
        print(f"  {k:16s} wall {v * 1e3:7.2f} ms/action ({v / med['torchrl_wrapper']:.3f}x torchrl)   "
              f"cpu {cmed[k] * 1e3:7.2f} ms ({cmed[k] / cmed['torchrl_wrapper']:.3f}x torchrl)")
    return med


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small config only, few repeats")
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=None)
    parser.add_argument("--threads", type=int, default=2,
                        help="torch intra-op threads (1 gives steadier numbers on a shared machine)")
    parser.add_argument("--repeats", type=int, default=None, help="override the number of repeats")
    parser.add_argument("--steps", type=int, default=None, help="override the timed steps per repeat")
    parser.add_argument("--variants", nargs="+", default=None,
                        help=f"training variants (default: all; fast ones: {', '.join(FAST)}, defog_fused)")
    parser.add_argument("--no-inference", action="store_true", help="skip the batch-1 latency part")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (training part only)")
    parser.add_argument("--rss", default=None, help="'report': peak RSS of 20 paper-size steps, fp32 vs bf16")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    from machine import describe

    print(describe(args.threads), flush=True)
    global DEVICE
    DEVICE = torch.device(args.device)
    warnings.filterwarnings("ignore")
    configs = args.configs or (["small"] if args.quick else ["small", "paper"])
    if args.rss:
        return rss_child(args.rss) if args.rss != "report" else rss_report(args.threads)
    variants = args.variants or ["dt", "defog", "defog_fused", *FAST, "odt", "odefog"]
    for config in configs:
        paper = config == "paper"
        repeats = args.repeats or (3 if args.quick or paper else 7)
        steps = args.steps or (1 if paper else (3 if args.quick else 10))
        bench_training(config, variants, repeats, steps)
        if not args.no_inference:
            bench_inference(config, repeats, 10 if paper else (30 if args.quick else 100))


def rss_child(precision):
    """20 paper-size DeFog steps in this process; prints the peak RSS (MiB)."""
    warnings.filterwarnings("ignore")
    name = {"fp32": "defog_fused", "bf16": "defog_bf16"}[precision]
    torch.manual_seed(0)
    step = make_variant(name, CONFIGS["paper"])
    td = batch(CONFIGS["paper"]["batch"])
    for _ in range(20):
        step(td)
    print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


def rss_report(threads):
    print("\n[peak RSS] 20 paper-size DeFog steps (DTLoss), one process each")
    out = {}
    for precision in ("fp32", "bf16"):
        res = subprocess.run([sys.executable, __file__, "--rss", precision, "--threads", str(threads)],
                             capture_output=True, text=True, check=True)
        out[precision] = float(res.stdout.strip().splitlines()[-1])
        print(f"  {precision}: {out[precision]:.0f} MiB")
    return out


if __name__ == "__main__":
    main()
