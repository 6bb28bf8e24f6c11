"""TorchRL's own hooks on the package's OfflineTrainer, at TorchRL's stage names and signatures."""
from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.trainers import EarlyStopping, LogScalar, LRSchedulerHook

from torchrl_defog.trainers import OfflineTrainer


class _Loss(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(1))

    def forward(self, td):
        return TensorDict({"loss_l2": ((self.w * td["x"]) ** 2).mean()}, [])


class _Buffer:
    def sample(self):
        return TensorDict({"x": torch.ones(4), ("next", "reward"): torch.full((4, 1), 2.0)}, [4])


class _Logger:
    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, value, step))


def _trainer(steps=10):
    loss = _Loss()
    opt = torch.optim.SGD(loss.parameters(), lr=0.1)
    return OfflineTrainer(loss, _Buffer(), opt, total_steps=steps, progress=False), opt


def test_lr_scheduler_hook_per_step_and_per_batch():
    for interval in ("optim", "batch"):
        trainer, opt = _trainer(6)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            LRSchedulerHook(torch.optim.lr_scheduler.StepLR(opt, step_size=2, gamma=0.5), interval=interval).register(trainer)
        trainer.train()
        assert opt.param_groups[0]["lr"] == pytest.approx(0.1 * 0.5 ** 3), interval  # 6 steps, halved every 2


def test_log_scalar_reaches_the_logger_and_early_stopping_stops():
    trainer, _ = _trainer(50)
    trainer.logger = _Logger()
    LogScalar(key=("next", "reward"), logname="r_training").register(trainer)
    stop = EarlyStopping(monitor="r_training", patience=3, mode="max", wait_for=0)
    stop.register(trainer)
    trainer.train()
    assert ("r_training", 2.0, 1) in trainer.logger.scalars
    # the reward never improves: stopped after patience steps without improvement, not at 50
    assert trainer.step == 4 and "did not improve" in stop.stop_reason


def test_torchrl_components_are_checkpointed():
    trainer, opt = _trainer(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        LRSchedulerHook(torch.optim.lr_scheduler.StepLR(opt, step_size=1, gamma=0.5), interval="optim").register(trainer)
    trainer.train()
    state = trainer.state_dict()
    assert state["modules"]["lr_scheduler"]["scheduler"]["last_epoch"] == 4
    again, opt2 = _trainer(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sched = torch.optim.lr_scheduler.StepLR(opt2, step_size=1, gamma=0.5)
        LRSchedulerHook(sched, interval="optim").register(again)
    again.load_state_dict(state)
    assert sched.last_epoch == 4
    with pytest.raises(KeyError, match="lr_scheduler"):
        _trainer(4)[0].load_state_dict(state)


def test_unknown_stage_names_both_vocabularies():
    trainer, _ = _trainer(1)
    with pytest.raises(ValueError, match=r"unknown stage 'post_batch'.*TorchRL's"):
        trainer.register_op("post_batch", lambda: None)


def test_steps_run_in_torchrl_trainer_loop_in_stage_order(monkeypatch):
    from torchrl.trainers import Trainer

    trainer, _ = _trainer(2)
    assert isinstance(trainer.loop, Trainer)
    calls = []
    loop_steps = []
    real_optim_steps = Trainer.optim_steps

    def spy(self, batch, **kw):  # the steps go through TorchRL's own optimisation loop
        loop_steps.append(batch.batch_size)
        return real_optim_steps(self, batch, **kw)

    monkeypatch.setattr(Trainer, "optim_steps", spy)
    for stage in ("pre_step", "post_optim", "end"):
        trainer.register_op(stage, lambda tr, s=stage: calls.append(s))
    trainer.register_op("batch_process", lambda b: calls.append("batch_process") or b)
    trainer.register_op("post_loss", lambda tr, loss: calls.append("post_loss"))
    trainer.register_op("post_step", lambda tr, logs: calls.append("post_step"))
    trainer.register_op("setup", lambda: calls.append("setup"))
    trainer.register_op("pre_steps_log", lambda b: calls.append(("pre_steps_log", trainer.collected_frames)))
    trainer.register_op("pre_optim_steps", lambda: calls.append("pre_optim_steps"))
    trainer.register_op("process_optim_batch", lambda b: calls.append(("process_optim_batch", b.batch_size)) or b)
    trainer.register_op("post_optim", lambda: calls.append("torchrl post_optim"))
    trainer.register_op("post_optim_log", lambda b: calls.append("post_optim_log"))
    trainer.register_op("post_steps", lambda: calls.append(("post_steps", trainer.step)))
    trainer.register_op("post_steps_log", lambda b: calls.append("post_steps_log"))
    trainer.register_op("shutdown", lambda: calls.append("shutdown"))
    trainer.train()
    one_step = lambda frames, step: [  # noqa: E731
        "pre_step", "batch_process", ("pre_steps_log", frames), "pre_optim_steps",
        ("process_optim_batch", torch.Size([4])), "post_loss", "post_optim", "torchrl post_optim", "post_optim_log",
        "post_step", ("post_steps", step), "post_steps_log",
    ]
    assert calls == ["setup", *one_step(1, 1), *one_step(2, 2), "shutdown", "end"]
    assert loop_steps == [torch.Size([4])] * 2 and trainer.loop._optim_count == 2


def test_interrupt_inside_the_loop_fires_shutdown_and_end_and_resumes():
    trainer, _ = _trainer(6)
    calls = []
    real = trainer.next_batch

    def interrupting():
        if trainer.step == 3 and not calls:
            calls.append("interrupted")
            raise KeyboardInterrupt
        return real()

    trainer.next_batch = interrupting
    trainer.register_op("shutdown", lambda: calls.append("shutdown"))
    trainer.register_op("end", lambda tr: calls.append("end"))
    trainer.train()
    assert trainer.interrupted and trainer.step == 3 and calls == ["interrupted", "shutdown", "end"]
    trainer.interrupted = False
    trainer.train()  # continues from step 3: the loop's counters follow the trainer's step
    assert trainer.step == 6 and trainer.collected_frames == 6 and trainer.loop._optim_count == 6


def test_the_loop_never_reads_the_padding_mask_back_to_count_frames():
    """TorchRL counts a collected batch's frames with ``mask.sum().item()``: a device sync per step
    on an accelerator. The per-batch stages get the batch without the mask; the loss the whole one."""

    class MaskedBuffer:
        def sample(self):
            return TensorDict({"x": torch.ones(4), ("collector", "mask"): torch.tensor([True, True, False, True])}, [4])

    class Loss(_Loss):
        seen = []

        def forward(self, td):
            self.seen.append(("collector", "mask") in td.keys(True))
            return super().forward(td)

    loss = Loss()
    trainer = OfflineTrainer(loss, MaskedBuffer(), torch.optim.SGD(loss.parameters(), lr=0.1), total_steps=3,
                             progress=False)
    per_batch = []
    trainer.register_op("pre_steps_log", lambda b: per_batch.append(("collector", "mask") in b.keys(True)))
    trainer.register_op("process_optim_batch", lambda b: per_batch.append(int(b["collector", "mask"].sum())) or b)
    trainer.train()
    assert per_batch == [False, 3] * 3 and Loss.seen == [True] * 3 and trainer.collected_frames == 3
