"""The package's hooks on TorchRL's own Trainer: TorchRL stage names and call signatures, the
freeze-trunk switch handing its optimiser to what steps there, resume through TorchRL's state."""
from __future__ import annotations

import copy
import warnings

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import DTLoss
from torchrl.trainers import Trainer, TrainerHookBase

from torchrl_defog.data import load_dataset, make_defog_buffer
from torchrl_defog.modules import DeFogActor, make_defog_policy
from torchrl_defog.trainers import CheckpointHook, DropMaskRefreshHook, EvalHook, FreezeTrunkHook, LogHook
from torchrl_defog.trainers import load_checkpoint

PER_BATCH = 2  # optimisation steps per collected batch


class _Collector:
    """The smallest thing TorchRL's Trainer iterates: an offline run has nothing to collect."""

    init_random_frames = 0

    def __iter__(self):
        while True:
            yield TensorDict({"x": torch.zeros(4, 1)}, [4])

    def shutdown(self):
        pass

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class _Logger:
    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, float(value), step))


def _parts(root, seed=0):
    torch.manual_seed(seed)
    data = load_dataset(root / "defog" / "hopper" / "medium-v0")
    rb = make_defog_buffer(data, context_len=5, batch_size=8, drop_rate=0.5, update_interval=3, seed=seed)
    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    net = DeFogActor(11, 3, cfg, max_drop_span=16)
    for m in net.modules():  # TorchRL's Trainer state holds no global RNG: exact resumes need no dropout
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    policy = make_defog_policy(net)
    loss = DTLoss(policy)
    return rb, net, policy, loss


def _trainer(rb, loss, steps, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL's own OptimizerHook deprecation
        trainer = Trainer(collector=_Collector(), total_frames=4 * steps // PER_BATCH, frame_skip=1,
                          optim_steps_per_batch=PER_BATCH, loss_module=loss,
                          optimizer=torch.optim.AdamW(loss.parameters(), lr=1e-3), logger=None,
                          progress_bar=False, **kw)

    def sample(batch: TensorDictBase) -> TensorDictBase:  # the optim batches: the frame-drop buffer
        return rb.sample()

    trainer.register_op("process_optim_batch", sample)
    return trainer


def _hooks(rb, policy, at_step=4):
    ft = FreezeTrunkHook(policy, rb.sampler, at_step=at_step, drop_rate=0.9,
                         make_optimizer=lambda params: torch.optim.AdamW(params, lr=1e-3))
    return ft, DropMaskRefreshHook(rb.sampler, every=3)


def test_hooks_are_torchrl_hooks():
    for cls in (FreezeTrunkHook, DropMaskRefreshHook, EvalHook, CheckpointHook, LogHook):
        assert issubclass(cls, TrainerHookBase), cls


def test_freeze_trunk_and_refresh_on_torchrl_trainer(tiny_dataset_root):
    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=8)
    ft, refresh = _hooks(rb, policy)
    ft.register(trainer)  # after the sampling op: still runs first (the switch precedes the draw)
    refresh.register(trainer)
    draws = []
    real = rb.sampler.request_redraw
    rb.sampler.request_redraw = lambda: (draws.append(trainer._optim_count), real())[1]
    seen = []
    trainer.register_op("post_optim", lambda: seen.append(
        {k: v.detach().clone() for k, v in net.named_parameters()}))
    trainer.train()
    assert trainer._optim_count == 8 and ft.switched and trainer.stage == "finetune"
    assert draws == [3, 5, 6]  # the hook after steps 3 and 6; the switch (in step 5) re-draws too
    assert rb.sampler.process.p == 0.9
    # the optimiser the hook built is the one TorchRL's OptimizerHook steps
    hook = trainer._modules["optimizer"]
    assert hook.optimizer is trainer.optimizer
    n_trainable = sum(p.numel() for g in trainer.optimizer.param_groups for p in g["params"])
    assert n_trainable < sum(p.numel() for p in net.parameters())
    # from the switch on only the drop-span embedding and the action head move
    moved = {k for k in seen[4] if not torch.equal(seen[4][k], seen[-1][k])}
    assert moved and all(("drop_span" in k) or ("action_layer" in k) for k in moved), sorted(moved)
    before = {k for k in seen[0] if not torch.equal(seen[0][k], seen[3][k])}
    assert any("drop_span" not in k and "action_layer" not in k for k in before)


def test_resume_through_torchrl_state_is_exact(tiny_dataset_root):
    def run(steps, state=None):
        rb, net, policy, loss = _parts(tiny_dataset_root)
        trainer = _trainer(rb, loss, steps=steps)
        for h in _hooks(rb, policy):
            h.register(trainer)
        if state is not None:
            trainer.load_state_dict(state)
        trainer.train()
        return trainer, net

    ref_trainer, ref = run(8)
    part, _ = run(6)
    state = copy.deepcopy(part.state_dict())
    assert state["freeze_trunk"]["switched"]
    resumed, net = run(8, state)
    assert resumed._optim_count == 8
    for (k, a), b in zip(ref.named_parameters(), net.parameters()):
        assert torch.equal(a, b), k


def test_eval_log_and_checkpoint_hooks_on_torchrl_trainer(tiny_dataset_root, tmp_path):
    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=6)
    logger = _Logger()
    calls = []
    EvalHook(lambda tr: (calls.append(tr._optim_count), {"score": 1.5})[1], every=2, actor=policy,
             logger=logger).register(trainer)
    LogHook(logger, every=2).register(trainer)
    CheckpointHook(tmp_path / "ck.pt", every=3).register(trainer)
    trainer.train()
    assert calls == [2, 4, 6]
    assert [s for s in logger.scalars if s[0] == "eval/score"] == [("eval/score", 1.5, 2), ("eval/score", 1.5, 4),
                                                                   ("eval/score", 1.5, 6)]
    assert {s[2] for s in logger.scalars if s[0].startswith("train/loss")} == {2, 4, 6}
    ck = load_checkpoint(tmp_path / "ck.pt")  # weights-only
    assert ck["trainer"]["state"]["_optim_count"] == 6


def test_a_scheduler_of_the_replaced_optimiser_needs_make_scheduler(tiny_dataset_root):
    from torchrl.trainers import LRSchedulerHook

    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=6)
    LRSchedulerHook(torch.optim.lr_scheduler.StepLR(trainer.optimizer, 2)).register(trainer)
    ft, _ = _hooks(rb, policy, at_step=2)
    ft.register(trainer)
    with pytest.raises(RuntimeError, match="make_scheduler"):
        trainer.train()
