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
