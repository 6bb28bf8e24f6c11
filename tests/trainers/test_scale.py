"""Devices, precision and compilation of the training step (the scale issue).

Device-agnostic tests take the ``device`` fixture (``DEFOG_TEST_DEVICE``, default cpu), so the
same file runs unchanged on a GPU machine (``benchmarks/gpu_check.sh``).
"""
from __future__ import annotations

import math
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.data import make_defog_buffer
from torchrl_defog.devices import resolve_device, resolve_precision
from torchrl_defog.modules import OnlineDeFogActor, make_defog_policy
from torchrl_defog.trainers import OfflineTrainer, make_optimizer

OBS, ACT, K = 11, 3, 5


def synthetic(n=600, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({
        "observation": torch.randn(n, OBS, generator=g),
        "action": torch.rand(n, ACT, generator=g) * 1.8 - 0.9,
        "episode": torch.arange(n) // 50,
        ("next", "observation"): torch.randn(n, OBS, generator=g),
        ("next", "reward"): torch.rand(n, 1, generator=g),
        ("next", "done"): (torch.arange(n) % 50 == 49).unsqueeze(-1),
    }, [n])


def build(precision="fp32", device="cpu", compile=False, data=None, hidden=32, steps=200):
    from torchrl.objectives import OnlineDTLoss

    device = torch.device(device)
    torch.manual_seed(0)
    cfg = OnlineDeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = hidden, 2, 2, 4 * hidden
    net = OnlineDeFogActor(OBS, ACT, cfg, max_drop_span=16)
    policy = make_defog_policy(net).to(device)
    loss = OnlineDTLoss(policy, alpha_init=0.1, target_entropy=-float(ACT)).to(device)
    rb = make_defog_buffer(synthetic() if data is None else data, context_len=K, batch_size=16, drop_rate=0.5,
                           update_interval=20, seed=0, device=device)
    trainer = OfflineTrainer(loss, rb, make_optimizer(loss, lr=1e-3, weight_decay=1e-3), total_steps=steps,
                             grad_clip=0.25, progress=False, device=device, precision=precision, compile=compile,
                             allow_slow_precision=True, allow_cpu_compile=True)  # parity, not speed
    return trainer, net, policy


def losses_of(trainer):
    seen = []
    trainer.register_op("post_step", lambda tr, logs: seen.append(logs["loss"]))
    trainer.train()
    return seen


def test_bf16_tracks_fp32_over_200_steps(device):
    """Same batches, same dropout masks, 200 steps: bf16 autocast's per-step losses stay within
    10% of fp32's (relative to 1 + |loss|; the Gaussian NLL starts in the thousands and falls to
    ~2), 1% on average, and within 0.05 over the last 50 steps (measured: 4%, 0.26%, 0.005)."""
    a = losses_of(build("fp32", device)[0])  # build, then train: each run seeds its dropout
    bf16, net, _ = build("bf16", device)
    b = losses_of(bf16)
    assert len(a) == len(b) == 200
    rel = [abs(x - y) / (1.0 + abs(x)) for x, y in zip(a, b)]
    assert max(rel) < 0.10 and sum(rel) / len(rel) < 0.01, (max(rel), sum(rel) / len(rel))
    assert max(abs(x - y) for x, y in zip(a[-50:], b[-50:])) < 0.05
    assert a[-1] < a[0] / 100  # it trained
    # parameters and optimiser state stay fp32 (master weights)
    assert all(p.dtype == torch.float32 for p in net.parameters())
    state = bf16.optimizer.state_dict()["state"]
    assert all(v.dtype == torch.float32 for s in state.values() for k, v in s.items() if k != "step")


def test_bf16_outputs_fp32_and_runs_the_trunk_in_bf16(device):
    _, net, _ = build("fp32", device)
    x = (torch.randn(4, K, OBS, device=device), torch.zeros(4, K, ACT, device=device),
         torch.randn(4, K, 1, device=device), torch.zeros(4, K, 1, dtype=torch.long, device=device))
    net.eval()
    with torch.autocast(device.type, dtype=torch.bfloat16):
        loc, scale = net(*x)
        tokens = net.transformer.tokens(*x)
    assert loc.dtype == scale.dtype == torch.float32
    assert tokens.dtype == torch.bfloat16
    ref_loc, _ = net(*x)
    torch.testing.assert_close(loc, ref_loc, atol=0.05, rtol=0.05)


def test_trunk_compiles_without_graph_breaks():
    import torch._dynamo

    _, net, _ = build("fp32")
    x = (torch.randn(4, K, OBS), torch.rand(4, K, ACT), torch.randn(4, K, 1), torch.randint(0, 5, (4, K, 1)))
    torch._dynamo.reset()
    for train, autocast in ((True, False), (True, True), (False, False)):
        net.train(train)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            explained = torch._dynamo.explain(net)(*x)
        assert explained.graph_break_count == 0, explained.break_reasons
        assert explained.graph_count == 1


def test_compiled_step_matches_eager():
    """torch.compile of the actor: same losses as eager within fp32 tolerance (dropout off, so
    the compiled graph's own RNG plays no part), and it is undone after training."""
    import torch._dynamo

    torch._dynamo.reset()
    compiled_calls = []
    original = OnlineDeFogActor.compile

    def counting_compile(self, *args, **kwargs):
        original(self, *args, **kwargs)
        inner = self._compiled_call_impl

        def call(*a, **k):
            compiled_calls.append(1)
            return inner(*a, **k)
        self._compiled_call_impl = call

    OnlineDeFogActor.compile = counting_compile
    runs = {}
    for compile in (False, True):
        trainer, net, _ = build("fp32", compile=compile, steps=4)  # built and trained in turn
        for m in net.modules():
            if isinstance(m, torch.nn.Dropout):
                m.p = 0.0
        runs[compile] = losses_of(trainer)
        assert [m is net for m in trainer._compiled] == []  # eager again for evaluation
        assert net._compiled_call_impl is None
        if compile:
            assert compiled_calls, "the compiled forward never ran"
    OnlineDeFogActor.compile = original
    for a, b in zip(runs[False], runs[True]):
        assert math.isclose(a, b, rel_tol=1e-4, abs_tol=1e-5), (runs[False], runs[True])


def test_compile_failure_falls_back_to_eager_with_a_warning(monkeypatch):
    trainer, net, _ = build("fp32", steps=3)

    def broken_compile(self, *args, **kwargs):
        def fail(*a, **k):
            raise RuntimeError("inductor exploded\nlong traceback")
        self._compiled_call_impl = fail

    monkeypatch.setattr(OnlineDeFogActor, "compile", broken_compile)
    trainer.compile = True
    with pytest.warns(UserWarning, match=r"torch.compile failed \(RuntimeError: inductor exploded\); training continues eagerly"):
        losses = losses_of(trainer)
    assert len(losses) == 3 and all(math.isfinite(v) for v in losses)


def test_logs_stay_on_device_until_read(device):
    trainer, _, _ = build("fp32", device, steps=2)
    logs = trainer.optim_step()
    raw = dict.__getitem__(logs, "loss")
    assert isinstance(raw, torch.Tensor) and raw.device.type == device.type
    assert isinstance(logs["loss"], float) and isinstance(trainer.last_logs, dict)


def test_deferred_non_finite_check_names_the_first_bad_step():
    trainer, net, _ = build("fp32", steps=30)
    trainer.check_every = 8
    calls = {"n": 0}
    forward = net.forward

    def poisoned(*args, **kwargs):
        calls["n"] += 1
        loc, scale = forward(*args, **kwargs)
        return (loc * float("nan"), scale) if calls["n"] == 11 else (loc, scale)

    net.forward = poisoned
    with pytest.raises(FloatingPointError, match=r"non-finite loss at step 10 \(checked every 8 steps"):
        trainer.train()
    assert trainer.corrupted_at == 10 and trainer.step == 15  # the step-15 loss was not applied


def test_sampler_and_storage_live_on_the_device(device):
    rb = make_defog_buffer(synthetic(), context_len=K, batch_size=8, drop_rate=0.5, seed=0, device=device)
    batch = rb.sample()
    assert batch.device.type == device.type and batch["observation"].device.type == device.type
    s = rb.sampler
    assert s.drop_mask.device.type == device.type and s.generator.device.type == device.type
    # the dropped reads follow the mask, on the device
    held = batch["index"] - batch["drop_span"].squeeze(-1)
    data = rb.storage._storage
    valid = batch["collector", "mask"]
    assert torch.equal(batch["observation"][valid], data["observation"][held[valid]])
    # state round trip on the device
    state = s.state_dict()
    again = make_defog_buffer(synthetic(), context_len=K, batch_size=8, drop_rate=0.5, seed=1, device=device)
    again.sampler.load_state_dict(state)
    assert torch.equal(again.sample()["index"], rb.sample()["index"])


def test_resolve_device_and_precision():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device must be one of"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda:0")
    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32" and resolve_precision("bf16", cpu, allow_slow=True) == "bf16"
    from torchrl_defog.devices import cpu_has_amx_bf16

    assert resolve_precision("auto", cpu) == ("bf16" if cpu_has_amx_bf16() else "fp32")
    with pytest.raises(ValueError, match="precision must be one of"):
        resolve_precision("fp16", cpu)


def test_train_run_on_the_device_and_evaluate_on_cpu(device, tiny_dataset_root, tmp_path):
    """A checkpoint trained on one device loads and evaluates on another."""
    from torchrl_defog.configs import get_preset
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent, train_run

    cfg = get_preset("tiny", dataset_root=str(tiny_dataset_root), device=str(device), precision="bf16",
                     allow_slow_precision=True, steps=6, finetune_steps=4, logger="none")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = train_run(cfg, tmp_path / "run", progress=False)
    assert math.isfinite(out["logs"]["loss"])
    agent = load_agent(out["final"])
    assert next(agent.policy.parameters()).device.type == "cpu"
    sweep = evaluate_drop_rates(agent.inference, "hopper", drop_rates=[0.0, 0.5], episodes=1, max_steps=10,
                                progress=False)
    assert len(sweep.episodes) == 2
    # and back onto the device: the sweep moves the env data to the policy and the actions back
    agent.policy.to(device)
    again = evaluate_drop_rates(agent.inference, "hopper", drop_rates=[0.0, 0.5], episodes=1, max_steps=10,
                                progress=False)
    if device.type == "cpu":
        assert [e["return"] for e in again.episodes] == [e["return"] for e in sweep.episodes]


@pytest.mark.parametrize("fast", [False, True])
def test_explicit_bf16_on_a_cpu_without_fast_bf16_is_refused(fast, monkeypatch, tiny_dataset_root, tmp_path, capsys):
    """The capability probe is faked both ways: refused (one line: CPU feature, measured
    slowdown, the override) without amx_bf16 / avx512_bf16, accepted with them; auto unchanged."""
    from torchrl_defog import devices
    from torchrl_defog.cli import main
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers.recipe import train_run

    monkeypatch.setattr(devices, "cpu_flags", lambda: {"avx2", "amx_bf16"} if fast else {"avx2", "fma"})
    cpu = torch.device("cpu")
    assert devices.cpu_has_fast_bf16() is fast and devices.cpu_has_amx_bf16() is fast
    assert resolve_precision("auto", cpu) == ("bf16" if fast else "fp32")
    if fast:
        assert resolve_precision("bf16", cpu) == "bf16"
        return
    msg = r"precision 'bf16' on .*: no amx_bf16 or avx512_bf16 CPU flag.*13x slower.*--allow-slow-precision"
    with pytest.raises(devices.SlowPrecisionError, match=msg):
        resolve_precision("bf16", cpu)
    assert resolve_precision("bf16", cpu, allow_slow=True) == "bf16"
    # the Python API: the trainer and train_run
    with pytest.raises(ValueError, match=msg):
        build("bf16", "cpu", steps=1)[0].__class__(None, None, None, total_steps=1, precision="bf16")
    cfg = get_preset("tiny", dataset_root=str(tiny_dataset_root), precision="bf16", steps=1, finetune_steps=0,
                     logger="none", device="cpu")
    with pytest.raises(ValueError, match=msg):
        train_run(cfg, tmp_path / "r", progress=False)
    assert not (tmp_path / "r" / "checkpoint.pt").exists()
    # the CLI: one line, exit 2; with the override it trains
    args = ["train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root), "--logger", "none",
            "--steps", "1", "--finetune-steps", "0", "--device", "cpu", "--precision", "bf16", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "c1")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no amx_bf16 or avx512_bf16" in err[0]
    assert main(args + ["--out", str(tmp_path / "c2"), "--allow-slow-precision"]) == 0


def test_compile_on_a_cpu_is_refused_with_the_measured_ratio(tiny_dataset_root, tmp_path, capsys):
    from torchrl_defog import devices
    from torchrl_defog.cli import main
    from torchrl_defog.configs import get_preset
    from torchrl_defog.trainers import OfflineTrainer
    from torchrl_defog.trainers.recipe import train_run

    msg = r"compile=True on the CPU: .* measured slower than eager .*0\.74-0\.82x.*compile stays for CUDA"
    with pytest.raises(devices.SlowCompileError, match=msg):
        OfflineTrainer(None, None, None, total_steps=1, compile=True, device="cpu")
    devices.check_compile(True, "cpu", allow=True)
    devices.check_compile(True, "cuda")  # CUDA keeps it (no device needed to decide)
    cfg = get_preset("tiny", dataset_root=str(tiny_dataset_root), compile=True, device="cpu", steps=1,
                     finetune_steps=0, logger="none")
    with pytest.raises(ValueError, match=msg):
        train_run(cfg, tmp_path / "r", progress=False)
    rc = main(["train", "--preset", "tiny", "--dataset-root", str(tiny_dataset_root), "--device", "cpu",
               "--compile", "--steps", "1", "--out", str(tmp_path / "c"), "--logger", "none", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "measured slower than eager" in err[0]
