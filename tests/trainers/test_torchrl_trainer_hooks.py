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

    def update_policy_weights_(self, *args, **kwargs):  # TorchRL's load_from_file syncs the policy
        pass


class _Logger:
    def __init__(self):
        self.scalars = []

    def log_scalar(self, name, value, step=None):
        self.scalars.append((name, float(value), step))


def _parts(root, seed=0, dropout=0.0):
    torch.manual_seed(seed)
    data = load_dataset(root / "defog" / "hopper" / "medium-v0")
    rb = make_defog_buffer(data, context_len=5, batch_size=8, drop_rate=0.5, update_interval=3, seed=seed)
    cfg = DeFogActor.default_config()
    cfg.n_embd, cfg.n_layer, cfg.n_head, cfg.n_inner = 16, 1, 1, 32
    net = DeFogActor(11, 3, cfg, max_drop_span=16)
    for m in net.modules():  # TorchRL's legacy trainer state holds no global RNG: exact there without dropout
        if isinstance(m, torch.nn.Dropout):
            m.p = dropout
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


#: (how the run is saved and resumed, dropout): the package's CheckpointHook and TorchRL's
#: Checkpoint keep the global RNG (exact with dropout), TorchRL's legacy state_dict does not
RESUME_PATHS = [("defog_checkpoint_hook", 0.1), ("torchrl_save_trainer", 0.0), ("torchrl_checkpoint", 0.1),
                ("torchrl_checkpoint_load", 0.1), ("torchrl_checkpoint_archive", 0.1)]


def _resume_run(root, tmp_path, path, dropout, steps, resume=False):
    """A run of ``steps`` optimisation steps saved through ``path`` (resumed from it first)."""
    from torchrl.checkpoint import Checkpoint

    tmp_path.mkdir(parents=True, exist_ok=True)
    rb, net, policy, loss = _parts(root, dropout=dropout)
    kw = {}
    if path == "torchrl_save_trainer":
        kw = dict(save_trainer_file=tmp_path / "trainer.pt", save_trainer_interval=10**9)
    elif path.startswith("torchrl_checkpoint"):
        fmt = "archive" if path.endswith("archive") else "directory"
        kw = dict(checkpoint=Checkpoint(format=fmt), save_trainer_file=tmp_path / "ckpt", save_trainer_interval=10**9)
    trainer = _trainer(rb, loss, steps=steps, **kw)
    ft, refresh = _hooks(rb, policy)
    ft.register(trainer)
    refresh.register(trainer)
    hook = None
    if path == "defog_checkpoint_hook":
        hook = CheckpointHook(tmp_path / "defog.pt", every=0)
        hook.register(trainer)
    if resume:
        torch.manual_seed(1234)  # the resumed process's RNG is not the saved one
        if hook is not None:
            hook.resume()
        elif path == "torchrl_checkpoint_load":
            trainer.checkpoint.load(tmp_path / "ckpt")
        else:
            trainer.load_from_file(kw["save_trainer_file"])
        assert ft.switched and trainer.stage == "finetune"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # TorchRL's legacy checkpoint format notice
        trainer.train()
    return trainer, net, rb, ft


@pytest.mark.parametrize("path,dropout", RESUME_PATHS, ids=[p for p, _ in RESUME_PATHS])
def test_resume_after_the_freeze_switch_is_exact_on_every_checkpoint_path(tiny_dataset_root, tmp_path, path,
                                                                          dropout):
    ref, ref_net, ref_rb, _ = _resume_run(tiny_dataset_root, tmp_path / "ref", path, dropout, steps=8)
    part, _, _, part_ft = _resume_run(tiny_dataset_root, tmp_path, path, dropout, steps=6)
    assert part._optim_count == 6 and part_ft.switched  # saved after the switch (at step 4)
    res, net, rb, ft = _resume_run(tiny_dataset_root, tmp_path, path, dropout, steps=8, resume=True)
    assert res._optim_count == 8
    for (k, a), b in zip(ref_net.named_parameters(), net.parameters()):
        assert torch.equal(a, b), k
    # the trunk is frozen, the finetune optimiser (over the trainable parameters) steps, with its state
    frozen = {k for k, p in net.named_parameters() if not p.requires_grad}
    assert frozen and all("drop_span" not in k and "action_layer" not in k for k in frozen)
    trainable = {id(p) for p in net.parameters() if p.requires_grad}
    assert {id(p) for g in res.optimizer.param_groups for p in g["params"]} == trainable
    assert res._modules["optimizer"].optimizer is res.optimizer
    if res.checkpoint is not None:
        assert res.checkpoint.components["optimizer"] is res.optimizer
    a, b = ref.optimizer.state_dict(), res.optimizer.state_dict()
    assert a["param_groups"] == b["param_groups"] and a["state"].keys() == b["state"].keys()
    for i in a["state"]:
        for key in a["state"][i]:
            assert torch.equal(torch.as_tensor(a["state"][i][key]), torch.as_tensor(b["state"][i][key])), (i, key)
    # the sampler: drop mask, process, generator and the mask-refresh count
    assert torch.equal(ref_rb.sampler.drop_mask, rb.sampler.drop_mask)
    assert rb.sampler.process.p == 0.9
    sa, sb = ref_rb.sampler.state_dict(), rb.sampler.state_dict()
    assert sa["num_draws"] == sb["num_draws"] and sa["num_batches"] == sb["num_batches"]
    assert torch.equal(sa["generator_state"], sb["generator_state"])


def test_a_switched_state_loaded_past_the_switch_is_refused(tiny_dataset_root):
    rb, net, policy, loss = _parts(tiny_dataset_root)
    trainer = _trainer(rb, loss, steps=6)
    ft, _ = _hooks(rb, policy)
    ft.register(trainer)
    state = copy.deepcopy(trainer.state_dict())  # before the switch
    trainer.train()
    with pytest.raises(RuntimeError, match=r"saved before the freeze-trunk switch \(at_step=4\) and this "
                                           r"trainer is already switched"):
        trainer.load_state_dict(state)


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
