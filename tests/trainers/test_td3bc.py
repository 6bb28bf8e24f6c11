"""TD3+BC baselines (method td3bc / td3bc_masked): the update is TD3's, runs go through the same
pipeline (checkpoint -> load_agent -> evaluate_drop_rates / defog eval) as DeFog's."""
import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_defog.configs import RunConfig, get_preset
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint
from torchrl_defog.trainers import td3bc as td3bc_mod
from torchrl_defog.trainers.distributed import DistInfo
from torchrl_defog.trainers.recipe import load_agent, train_run
from torchrl_defog.trainers.td3bc import (
    TD3BCActorHook,
    TD3BCCriticLoss,
    make_td3bc_actor,
    make_td3bc_critic,
    make_td3bc_loss,
    to_transitions,
)

OBS, ACT = 5, 2


def _cfg(root, **kw):
    kw = {"method": "td3bc_masked", "steps": 24, "td3bc_hidden": 16, "td3bc_batch_size": 32, **kw}
    return get_preset("tiny", dataset_root=str(root), logger="none", **kw)


def _batches(n, size=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [
        TensorDict(
            {
                "observation": torch.randn(size, 1, OBS, generator=g),
                "action": torch.rand(size, 1, ACT, generator=g) * 2 - 1,
                ("next", "observation"): torch.randn(size, 1, OBS, generator=g),
                ("next", "reward"): torch.randn(size, 1, 1, generator=g),
                ("next", "done"): torch.zeros(size, 1, 1, dtype=torch.bool),
                ("next", "terminated"): torch.rand(size, 1, 1, generator=g) < 0.1,
            },
            [size, 1],
        )
        for _ in range(n)
    ]


def _setup(seed=0):
    torch.manual_seed(seed)
    actor = make_td3bc_actor(torch.zeros(OBS), torch.ones(OBS), -torch.ones(ACT), torch.ones(ACT), hidden=8)
    critic = make_td3bc_critic(torch.zeros(OBS), torch.ones(OBS), ACT, hidden=8)
    loss = make_td3bc_loss(actor, critic)
    from torchrl.objectives import SoftUpdate

    return actor, loss, SoftUpdate(loss, tau=0.1)


class _ListBuffer:
    def __init__(self, batches):
        self.batches, self.i = batches, 0

    def sample(self):
        self.i += 1
        return self.batches[self.i - 1]


def _params(loss, name):
    return {k: v.detach().clone() for k, v in getattr(loss, name).items(True, True)}


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def _trainer(loss, target, batches, freq=2, before_actor=None):
    trainer = OfflineTrainer(
        TD3BCCriticLoss(loss), _ListBuffer(batches), td3bc_mod._optimizer(loss, 1e-2),
        total_steps=len(batches), progress=False,
    )
    trainer.register_op("batch_process", to_transitions)
    if before_actor is not None:
        trainer.register_op("post_optim", before_actor)
    trainer.register_hook(TD3BCActorHook(loss, target, freq))
    return trainer


def test_trainer_update_equals_two_optimiser_td3_loop():
    """OfflineTrainer + TD3BCActorHook == the canonical loop (critic step, then every
    policy_freq steps the actor step on the updated critic and the target update), two Adams."""
    batches = _batches(5)
    _, loss_a, target_a = _setup()
    torch.manual_seed(1)
    _trainer(loss_a, target_a, batches, freq=2).train()

    _, loss_b, target_b = _setup()
    actor_opt = torch.optim.Adam(loss_b.actor_network_params.values(True, True), lr=1e-2)
    critic_opt = torch.optim.Adam(loss_b.qvalue_network_params.values(True, True), lr=1e-2)
    torch.manual_seed(1)
    for step, batch in enumerate(batches, 1):
        batch = batch.squeeze(1)
        lq, _ = loss_b.qvalue_loss(batch)
        critic_opt.zero_grad()
        lq.backward()
        critic_opt.step()
        if step % 2 == 0:
            la, _ = loss_b.actor_loss(batch)
            actor_opt.zero_grad()
            la.backward()
            actor_opt.step()
            target_b.step()
    sa, sb = loss_a.state_dict(), loss_b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:  # actor, critics and both target networks
        torch.testing.assert_close(sa[k], sb[k], rtol=0, atol=1e-6, msg=k)


def test_critic_step_leaves_actor_and_actor_step_leaves_critic():
    actor, loss, target = _setup()
    seen = {}
    trainer = _trainer(loss, target, _batches(2), freq=2,
                       before_actor=lambda tr: seen.update(q_before_actor=_params(loss, "qvalue_network_params")))
    a0, q0 = _params(loss, "actor_network_params"), _params(loss, "qvalue_network_params")
    ta0, tq0 = _params(loss, "target_actor_network_params"), _params(loss, "target_qvalue_network_params")
    logs = trainer.optim_step()  # step 1: critic only
    assert "loss_actor" not in logs and set(logs) >= {"loss_qvalue", "q_pred", "q_target"}
    a1, q1 = _params(loss, "actor_network_params"), _params(loss, "qvalue_network_params")
    assert _same(a0, a1) and not _same(q0, q1)
    assert _same(ta0, _params(loss, "target_actor_network_params"))
    assert _same(tq0, _params(loss, "target_qvalue_network_params"))
    # step 2: the critic step, then the actor step; the actor step alone must not move the critic
    trainer.optim_step()
    assert _same(seen["q_before_actor"], _params(loss, "qvalue_network_params"))
    assert not _same(a1, _params(loss, "actor_network_params"))
    assert not _same(ta0, _params(loss, "target_actor_network_params"))
    # the Actor module itself is what the loss trains (it goes into the checkpoint)
    for (k, v), (_, w) in zip(actor.state_dict().items(), loss.actor_network_params.items(True, True)):
        assert v.data_ptr() == w.data_ptr(), k


def test_actor_is_a_tensordict_module_on_the_held_observation():
    actor = make_td3bc_actor(torch.full((OBS,), 3.0), torch.full((OBS,), 2.0), torch.tensor([-2.0, 0.0]),
                             torch.tensor([2.0, 1.0]), hidden=8)
    assert isinstance(actor, TensorDictModuleBase) and actor.in_keys == ["observation"]
    td = actor(TensorDict({"observation": 3.0 + 100 * torch.randn(64, OBS)}, [64]))
    a = td["action"]
    assert (a[:, 0].abs() <= 2).all() and (a[:, 1] >= 0).all() and (a[:, 1] <= 1).all()
    state = actor.state_dict()
    assert any(torch.equal(v, torch.full((OBS,), 3.0)) for v in state.values())  # normalisation saved
    with pytest.raises(ValueError, match="action_low"):
        make_td3bc_actor(torch.zeros(OBS), torch.ones(OBS), torch.ones(ACT), torch.ones(ACT))
    with pytest.raises(ValueError, match=r"\[batch, 1\].*\(4, 3\)"):
        to_transitions(TensorDict({}, [4, 3]))


def test_train_load_eval(tiny_dataset_root, tmp_path, monkeypatch):
    from torchrl_defog.eval import evaluate_drop_rates

    seen = []
    monkeypatch.setattr(td3bc_mod, "to_transitions", lambda b: seen.append(to_transitions(b)) or seen[-1])
    out = train_run(_cfg(tiny_dataset_root), tmp_path / "run", progress=False)
    ck = load_checkpoint(out["final"])
    assert {"config", "stats", "model_kwargs", "policy_state", "step"} <= set(ck)
    assert ck["step"] == 24 and ck["config"]["method"] == "td3bc_masked"
    assert all(math.isfinite(v) for v in out["logs"].values()) and "loss_actor" in out["logs"]
    # train-time dropping at drop_rate 0.5; both ends of a transition are the held view
    batch = torch.cat(seen)
    assert batch.shape == (24 * 32,)
    assert 0.3 < batch["frame_dropped"].float().mean() < 0.7
    held_next = batch["next", "frame_dropped"].squeeze(-1)
    assert held_next.any()
    assert torch.equal(batch["next", "observation"][held_next], batch["observation"][held_next])
    # the env's action box, not the data's range
    assert ck["stats"]["action_low"] == [-1.0, -1.0, -1.0]
    # policy_state is the trained actor (it moved from its initialisation)
    torch.manual_seed(0)
    init = td3bc_mod.build_td3bc_actor(RunConfig.from_dict(ck["config"]), load_agent(out["final"]).stats)
    assert any(not torch.equal(v, ck["policy_state"][k]) for k, v in init.state_dict().items())

    agent = load_agent(out["final"])
    assert agent.name == "td3bc_masked" and agent.step == 24 and agent.inference is agent.policy
    obs = torch.randn(3, agent.stats.obs_dim)
    assert agent.inference(TensorDict({"observation": obs}, [3]))["action"].shape == (3, 3)
    sweep = evaluate_drop_rates(agent.inference, agent.cfg.env, drop_rates=[0.0, 0.8], episodes=1,
                                max_steps=20, progress=False, agent=agent.name)
    rows = sweep.summary()
    assert [r["drop_rate"] for r in rows] == [0.0, 0.8] and all(math.isfinite(r["return_mean"]) for r in rows)


def test_clean_td3bc_drops_nothing(tiny_dataset_root, tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(td3bc_mod, "to_transitions", lambda b: seen.append(to_transitions(b)) or seen[-1])
    train_run(_cfg(tiny_dataset_root, method="td3bc", steps=4), tmp_path / "clean", progress=False)
    batch = torch.cat(seen)
    assert not batch["frame_dropped"].any() and not batch["next", "frame_dropped"].any()


def test_resume_equals_uninterrupted(tiny_dataset_root, tmp_path, monkeypatch):
    ref = train_run(_cfg(tiny_dataset_root), tmp_path / "ref", progress=False)
    real_step = OfflineTrainer.next_batch
    fired = {"done": False}

    def interrupting(self):
        if self.step == 13 and not fired["done"]:  # between a critic step and the next actor step
            fired["done"] = True
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(OfflineTrainer, "next_batch", interrupting)
    part = train_run(_cfg(tiny_dataset_root), tmp_path / "part", progress=False)
    assert part.get("interrupted") and load_checkpoint(part["checkpoint"])["trainer"]["step"] == 13
    resumed = train_run(_cfg(tiny_dataset_root), tmp_path / "part", resume=True, progress=False)
    a = load_checkpoint(ref["checkpoint"])["trainer"]["loss_module"]
    b = load_checkpoint(resumed["checkpoint"])["trainer"]["loss_module"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)  # incl. target networks
    pa, pb = load_checkpoint(ref["final"])["policy_state"], load_checkpoint(resumed["final"])["policy_state"]
    assert all(torch.equal(pa[k], pb[k]) for k in pa)


def test_cli_train_and_eval(tiny_dataset_root, tmp_path):
    from torchrl_defog.cli import main

    rc = main(["train", "--preset", "tiny", "--method", "td3bc", "--dataset-root", str(tiny_dataset_root),
               "--steps", "6", "--td3bc-hidden", "8", "--td3bc-batch-size", "16", "--logger", "none",
               "--out", str(tmp_path / "cli"), "--no-progress"])
    assert rc == 0
    rc = main(["eval", f"td3bc={tmp_path / 'cli' / 'final.pt'}", "--drop-rates", "0,0.8", "--episodes", "1",
               "--max-steps", "20", "--out", str(tmp_path / "eval"), "--no-progress"])
    assert rc == 0 and (tmp_path / "eval" / "td3bc.csv").exists()


def test_bad_config_and_ddp(tiny_dataset_root, tmp_path, monkeypatch):
    from torchrl_defog.trainers import recipe

    with pytest.raises(ValueError, match="td3bc_tau"):
        _cfg(tiny_dataset_root, td3bc_tau=1.5)
    with pytest.raises(ValueError, match="td3bc_policy_freq"):
        _cfg(tiny_dataset_root, td3bc_policy_freq=0)
    with monkeypatch.context() as m:
        m.setattr(recipe, "init_distributed", lambda: DistInfo(rank=0, world_size=2))
        with pytest.raises(NotImplementedError, match="'td3bc_masked' trains on one process"):
            train_run(_cfg(tiny_dataset_root), tmp_path / "ddp", progress=False)
    frames = TensorDict({"observation": torch.zeros(4, 4, 84, 84), "action": torch.zeros(4, 1, dtype=torch.int64)}, [4])
    with pytest.raises(ValueError, match="continuous actions.*int64"):
        td3bc_mod.check_transition_data("td3bc", frames)
    # Atari envs have discrete actions: refused at config time
    with pytest.raises(ValueError, match="'td3bc' needs continuous actions; atari env 'breakout'"):
        get_preset("breakout-expert-small", method="td3bc")
    # the old entry point says where it went
    with pytest.raises(AttributeError, match="train_td3bc moved: .*train_run"):
        td3bc_mod.train_td3bc
    # DeFog's defaults are untouched by the TD3+BC fields
    assert RunConfig().method == "defog" and get_preset("hopper-medium-small").lr == 1e-3
