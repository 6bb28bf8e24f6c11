import signal
import subprocess
import sys
import textwrap

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.trainers import (
    CheckpointHook,
    EvalHook,
    OfflineTrainer,
    load_checkpoint,
    make_optimizer,
    save_checkpoint,
    warmup_schedule,
)


class ToySampler:
    """Sampler with its own generator and a counter, like FrameDropSampler."""

    def __init__(self, seed=0):
        self.gen = torch.Generator().manual_seed(seed)
        self.count = 0

    def state_dict(self):
        return {"gen": self.gen.get_state(), "count": self.count}

    def load_state_dict(self, s):
        self.gen.set_state(s["gen"])
        self.count = s["count"]


class ToyBuffer:
    def __init__(self, seed=0):
        self._sampler = ToySampler(seed)

    def sample(self):
        self._sampler.count += 1
        x = torch.randn(8, 4, generator=self._sampler.gen)
        return TensorDict({"x": x, "y": x.sum(-1, keepdim=True)}, [8])


class ToyLoss(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.Dropout(0.3), torch.nn.Linear(16, 1))

    def forward(self, td):
        return TensorDict({"loss_l2": ((self.net(td["x"]) - td["y"]) ** 2).mean()}, [])


def _make(seed=0, steps=30, ckpt=None, every=0):
    torch.manual_seed(seed)
    loss = ToyLoss()
    opt = make_optimizer(loss, lr=1e-2, weight_decay=1e-3)
    tr = OfflineTrainer(loss, ToyBuffer(seed), opt, total_steps=steps, scheduler=warmup_schedule(opt, 5),
                        grad_clip=1.0, progress=False)
    if ckpt is not None:
        tr.register_hook(CheckpointHook(ckpt, every=every))
    return tr, loss


def test_loss_decreases_and_grad_clip_after_backward():
    tr, loss = _make(steps=200)
    logs = []
    tr.register_op("post_step", lambda t, l: logs.append(l))
    tr.train()
    assert logs[-1]["loss"] < logs[0]["loss"]
    # clip is applied after backward: the reported norm is the real one, so it is > 0
    assert all(l["grad_norm"] > 0 for l in logs)


def test_warmup_schedule():
    tr, _ = _make(steps=6)
    lrs = []
    tr.register_op("post_step", lambda t, l: lrs.append(l["lr"]))
    tr.train()
    # lr logged after the scheduler step: (s+1)/5 of the base, then constant
    assert lrs[:5] == pytest.approx([1e-2 * min((s + 2) / 5, 1.0) for s in range(5)])
    assert lrs[-1] == pytest.approx(1e-2)


def test_hooks_fire_in_order():
    tr, _ = _make(steps=2)
    order = []
    tr.register_op("pre_step", lambda t: order.append("pre_step"))
    tr.register_op("batch_process", lambda b: order.append("batch_process") or b)
    tr.register_op("post_loss", lambda t, l: order.append("post_loss"))
    tr.register_op("post_optim", lambda t: order.append("post_optim"))
    tr.register_op("post_step", lambda t, l: order.append("post_step"))
    tr.register_op("end", lambda t: order.append("end"))
    tr.train()
    step = ["pre_step", "batch_process", "post_loss", "post_optim", "post_step"]
    assert order == step + step + ["end"]
    with pytest.raises(ValueError, match="unknown stage"):
        tr.register_op("nope", lambda t: None)


def test_eval_hook_switches_dropout_off_and_back():
    tr, loss = _make(steps=4)
    modes = []
    tr.register_hook(EvalHook(lambda t: modes.append(loss.training) or {"score": 1.0}, every=2, actor=loss))
    tr.train()
    assert modes == [False, False]
    assert loss.training  # back to train mode for the updates


def test_resume_equals_uninterrupted(tmp_path):
    full, loss_full = _make(steps=30)
    full.train()

    ckpt = tmp_path / "ck.pt"
    part, _ = _make(steps=12, ckpt=ckpt, every=0)
    part.train()  # the end hook writes the checkpoint at step 12
    resumed, loss_res = _make(seed=123, steps=30, ckpt=tmp_path / "ck2.pt")  # different init on purpose
    resumed.load_state_dict(load_checkpoint(ckpt)["trainer"])
    assert resumed.step == 12
    resumed.train()
    for a, b in zip(loss_full.state_dict().values(), loss_res.state_dict().values()):
        assert torch.equal(a, b)


def test_atomic_checkpoint_never_partial(tmp_path):
    path = tmp_path / "ck.pt"
    save_checkpoint(path, {"x": torch.zeros(3)})
    # a writer killed mid-write leaves the old checkpoint intact
    script = textwrap.dedent(f"""
        import torch, os, signal
        from torchrl_defog.trainers import checkpoint as c
        real = torch.save
        def dying_save(obj, f):
            f.write(b"partial garbage")
            f.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        torch.save = dying_save
        c.save_checkpoint({str(path)!r}, {{"x": torch.ones(3)}})
    """)
    proc = subprocess.run([sys.executable, "-c", script])
    assert proc.returncode == -signal.SIGKILL
    assert torch.equal(load_checkpoint(path)["x"], torch.zeros(3))


def test_load_checkpoint_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.pt")
    torch.save({"a": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a torchrl_defog checkpoint"):
        load_checkpoint(tmp_path / "other.pt")


def test_keyboard_interrupt_saves_checkpoint(tmp_path):
    ckpt = tmp_path / "ck.pt"
    tr, _ = _make(steps=100, ckpt=ckpt, every=0)

    def interrupt(t, logs):
        if t.step == 7:
            raise KeyboardInterrupt

    tr.register_op("post_step", interrupt)
    tr.train()
    assert tr.interrupted
    assert load_checkpoint(ckpt)["trainer"]["step"] == 7


def test_drop_mask_refresh_hook_follows_optimiser_steps():
    from torchrl_defog.data import make_defog_buffer
    from torchrl_defog.trainers import DropMaskRefreshHook

    n = 200
    episode = torch.arange(n) // 50
    data = TensorDict({
        "observation": torch.arange(n, dtype=torch.float32)[:, None].repeat(1, 4),
        "action": torch.zeros(n, 1),
        "episode": episode,
        ("next", "reward"): torch.ones(n, 1),
        ("next", "done"): (torch.arange(n) % 50 == 49)[:, None],
        ("next", "terminated"): (torch.arange(n) % 50 == 49)[:, None],
        ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
    }, [n])
    rb = make_defog_buffer(data, context_len=4, batch_size=8, drop_rate=0.5, update_interval=None, seed=0)

    class Loss(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(4))

        def forward(self, td):
            return TensorDict({"loss_l2": (self.w * td["observation"]).pow(2).mean() * 1e-6}, [])

    loss = Loss()
    tr = OfflineTrainer(loss, rb, make_optimizer(loss, lr=1e-3, weight_decay=0.0), total_steps=7, progress=False)
    tr.register_hook(DropMaskRefreshHook(rb.sampler, every=3))
    draws = []
    tr.register_op("pre_step", lambda t: draws.append(rb.sampler.num_draws))
    tr.train()
    # first draw on the first sample; re-draws requested after steps 3 and 6
    assert draws == [0, 1, 1, 1, 2, 2, 2]
    rb.sample()
    assert rb.sampler.num_draws == 3
    with pytest.raises(ValueError, match="every"):
        DropMaskRefreshHook(rb.sampler, every=0)
