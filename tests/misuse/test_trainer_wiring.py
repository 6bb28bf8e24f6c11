"""Misuse: wiring the package's stages and policies into TorchRL's Trainer (its checkpointing, its
hooks) wrongly, or TorchRL's hooks into the package's OfflineTrainer."""
from __future__ import annotations

import copy
import warnings

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.modules import DeFogActor, make_defog_policy

from ..trainers.test_torchrl_trainer_hooks import _hooks, _parts, _trainer


def _rotation_run(root, tmp_path, steps, resume=False):
    from torchrl.checkpoint import Checkpoint, CheckpointRotation

    rb, net, policy, loss = _parts(root, dropout=0.1)
    trainer = _trainer(rb, loss, steps=steps, checkpoint=Checkpoint(), save_trainer_interval=3,
                       checkpoint_rotation=CheckpointRotation(tmp_path / "rotation", keep_last=2))
    ft, refresh = _hooks(rb, policy)
    ft.register(trainer)
    refresh.register(trainer)
    if resume:
        torch.manual_seed(99)
        trainer.load_from_file(tmp_path / "rotation")  # the rotation's newest checkpoint
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        trainer.train()
    return trainer, net


def test_resume_through_torchrl_checkpoint_rotation_after_the_freeze_switch(tiny_dataset_root, tmp_path):
    """Documented: the path TorchRL 0.15's FutureWarning asks for (Trainer(checkpoint=Checkpoint(),
    checkpoint_rotation=...)) resumes after the freeze-trunk switch with the trunk frozen, the
    finetune optimiser and the same weights as a straight run (dropout on: the RNG is restored)."""
    _, ref = _rotation_run(tiny_dataset_root, tmp_path / "ref", 8)
    _rotation_run(tiny_dataset_root, tmp_path, 6)
    trainer, net = _rotation_run(tiny_dataset_root, tmp_path, 8, resume=True)
    assert trainer.stage == "finetune" and trainer.checkpoint.components["optimizer"] is trainer.optimizer
    assert {id(p) for g in trainer.optimizer.param_groups for p in g["params"]} == {
        id(p) for p in net.parameters() if p.requires_grad} != {id(p) for p in net.parameters()}
    assert all(torch.equal(a, b) for a, b in zip(ref.parameters(), net.parameters()))


def test_a_state_from_before_the_switch_loaded_after_it(tiny_dataset_root):
    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=6)
    _hooks(rb, policy)[0].register(trainer)
    state = copy.deepcopy(trainer.state_dict())
    trainer.train()
    with pytest.raises(RuntimeError) as err:
        trainer.load_state_dict(state)
    assert str(err.value) == (
        "FreezeTrunkHook: the state was saved before the freeze-trunk switch (at_step=4) and this trainer is already "
        "switched: resume into a fresh trainer through trainer.load_from_file(path), trainer.checkpoint.load(path) or "
        "trainer.load_state_dict(state), which re-apply the switch before the optimiser state loads")


def test_lr_scheduler_hook_of_the_optimiser_the_switch_replaces(tiny_dataset_root):
    from torchrl.trainers import LRSchedulerHook

    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=6)
    LRSchedulerHook(torch.optim.lr_scheduler.StepLR(trainer.optimizer, 2)).register(trainer)
    _hooks(rb, policy, at_step=2)[0].register(trainer)
    with pytest.raises(RuntimeError) as err:
        trainer.train()
    assert str(err.value) == (
        "LRSchedulerHook steps a scheduler of the optimiser the freeze-trunk switch replaces: give "
        "FreezeTrunkHook(make_scheduler=...) so that it steps the new one")


def test_a_defog_policy_fed_a_plain_dt_batch():
    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    policy = make_defog_policy(DeFogActor(4, 2, cfg))
    batch = TensorDict({"observation": torch.randn(2, 5, 4), "action": torch.zeros(2, 5, 2),
                        "return_to_go": torch.randn(2, 5, 1)}, [2, 5])  # e.g. TorchRL's SliceSampler buffer
    with pytest.raises(KeyError) as err:
        policy(batch)
    assert err.value.args[0] == (
        "DeFog policy: its input has no drop-span entry 'drop_span' (input keys: ['action', 'observation', "
        "'return_to_go']); an env provides it with FrameDropTransform (TorchRL's DT layout stacks it into '*_cat' "
        "with UnsqueezeTransform + CatFrames), a replay buffer with make_defog_buffer (renamed by its "
        "RenameTransform); make_defog_policy(..., allow_missing_drop_span=True) acts without it (no drop-span "
        "embedding), drop_span_key=None builds a span-free policy")


def test_torchrl_optimizer_hook_on_the_package_trainer():
    from torchrl.trainers import OptimizerHook

    from torchrl_defog.trainers import OfflineTrainer, make_optimizer

    class Loss(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.ones(1))

        def forward(self, td):
            return TensorDict({"loss": (self.w * td["x"]).sum()}, [])

    loss = Loss()
    optimizer = make_optimizer(loss, lr=0.1, weight_decay=0.0)
    trainer = OfflineTrainer(loss, None, optimizer, total_steps=2, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL's own OptimizerHook deprecation
        hook = OptimizerHook(optimizer)
    with pytest.raises(ValueError) as err:
        hook.register(trainer)
    assert str(err.value) == (
        "stage 'optimizer' belongs to TorchRL's default optimisation step, which OfflineTrainer replaces with its own "
        "(loss, backward, clip, optimiser and scheduler steps): give the optimiser as OfflineTrainer(optimizer=...), "
        "a scheduler as scheduler= or LRSchedulerHook, and read the loss at the package's 'post_loss' stage "
        "(op(trainer, loss_td))")


def test_resuming_the_package_trainer_without_a_torchrl_component_it_saved():
    from torchrl.trainers import LRSchedulerHook

    from torchrl_defog.trainers import OfflineTrainer, make_optimizer

    def trainer(with_scheduler):
        loss = torch.nn.Linear(1, 1)
        optimizer = make_optimizer(loss, lr=0.1, weight_decay=0.0)
        tr = OfflineTrainer(loss, None, optimizer, total_steps=2, progress=False)
        if with_scheduler:
            LRSchedulerHook(torch.optim.lr_scheduler.StepLR(optimizer, 2)).register(tr)
        return tr

    state = trainer(True).state_dict()
    with pytest.raises(KeyError) as err:
        trainer(False).load_state_dict(state)
    assert err.value.args[0] == ("the checkpoint holds the state of TorchRL component 'lr_scheduler', which this "
                                 "trainer has not registered (registered: [])")
