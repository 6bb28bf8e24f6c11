"""The online stage (ODT / OnDeFog finetuning): tiny model, a few dozen env steps per run."""
import subprocess
import sys

import pytest
import torch
from tensordict import TensorDict

from torchrl_defog.configs import RunConfig, get_preset
from torchrl_defog.data.trajectory_buffer import TrajectoryReplayBuffer, relabel_return_to_go, top_trajectories
from torchrl_defog.trainers import OfflineTrainer, load_checkpoint
from torchrl_defog.trainers.recipe import load_agent, train_run

# 30 offline steps (20 main + 10 freeze-trunk), then 4 online steps: 2 collections of 1 trajectory
# (at most 30 env steps each), 2 updates after each
ONLINE = dict(online_steps=4, online_updates_per_rollout=2, eval_max_steps=30, online_buffer_size=5,
              online_frames_per_batch=10)


def _cfg(root, **kw):
    return get_preset("tiny", dataset_root=str(root), logger="none", **{**ONLINE, **kw})


def _state_equal(a, b):
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _online_hook_state(ck):
    return next(h for h in ck["trainer"]["hooks"] if isinstance(h, dict) and "buffer" in h)


def _traj(length, reward, obs_dim=4):
    return TensorDict({"observation": torch.randn(length, obs_dim), "action": torch.zeros(length, 2),
                       ("next", "reward"): torch.full((length, 1), float(reward))}, [length])


def test_buffer_fifo_hindsight_and_state():
    rb = TrajectoryReplayBuffer(3, context_len=4, batch_size=5, drop_rate=0.5, update_interval=2, seed=0)
    rb.extend([_traj(6, 1.0), _traj(5, 2.0)])
    assert rb.extend([_traj(7, 3.0), _traj(4, 4.0)]) == 1  # the oldest (reward 1) leaves
    assert rb.returns().tolist() == [10.0, 21.0, 16.0]
    rtg = rb.trajectory(1)["return_to_go"].squeeze(-1)
    assert rtg.tolist() == [21.0, 18.0, 15.0, 12.0, 9.0, 6.0, 3.0]  # hindsight, not any target
    assert len(set(int(rb.trajectory(i)["episode"][0]) for i in range(3))) == 3
    batch = rb.sample()
    assert batch.shape == (5, 4) and batch["drop_span"].shape == (5, 4, 1)
    valid = batch["collector", "mask"]
    # dropped steps read the observation of the last kept step of the same trajectory
    assert bool((batch["episode"][valid] >= 0).all())
    # state round trip (plain data) -> identical next batches
    state, sstate = rb.state_dict(), rb.sampler.state_dict()
    other = TrajectoryReplayBuffer(3, context_len=4, batch_size=5, drop_rate=0.5, update_interval=2, seed=1)
    other.load_state_dict(state)
    other.sampler.load_state_dict(sstate)
    for _ in range(3):
        a, b = rb.sample(), other.sample()
        assert torch.equal(a["observation"], b["observation"]) and torch.equal(a["drop_span"], b["drop_span"])
    with pytest.raises(ValueError, match="per-step shape"):
        rb.extend([_traj(5, 1.0, obs_dim=3)])


def test_top_trajectories_and_relabel():
    data = torch.cat([_traj(3, r) for r in (5.0, 1.0, 3.0)]).clone()
    data.set("episode", torch.tensor([0, 0, 0, 1, 1, 1, 2, 2, 2]))
    top = top_trajectories(data, 2)
    assert [float(t["next", "reward"].sum()) for t in top] == [9.0, 15.0]  # best two, worst first
    assert relabel_return_to_go(top[1])["timestep"].squeeze(-1).tolist() == [0, 1, 2]


def test_online_stage_defog(tiny_dataset_root, tmp_path):
    out = train_run(_cfg(tiny_dataset_root), tmp_path / "run", progress=False)
    offline, final = load_checkpoint(out["offline"]), load_checkpoint(out["final"])
    assert offline["step"] == 30 and offline["stage"] == "offline" and final["step"] == 34
    ck = load_checkpoint(out["checkpoint"])
    assert ck["trainer"]["stage"] == "online"
    hook = _online_hook_state(ck)
    assert [h["collection"] for h in hook["history"]] == [0, 1]
    assert [h["step"] for h in hook["history"]] == [30, 32]
    assert all(1 <= h["env_steps"] <= 30 for h in hook["history"])
    # DeFog online: the collecting env drops frames at the main-stage rate (0.5)
    assert out["online"]["drop_rate"] == 0.5 and out["online"]["collections"] == 2
    assert out["online"]["target_return"] > 0
    # the online stage trains the whole model again (the trunk was frozen in the finetune stage)
    changed = {k for k in offline["policy_state"] if not torch.equal(offline["policy_state"][k], final["policy_state"][k])}
    assert any(("drop_span" not in k) and ("action_layer" not in k) for k in changed), sorted(changed)
    # FIFO of 5: the 4 offline seeds (the whole tiny dataset), then the two collected trajectories
    # (the second one evicts the worst seed), relabelled in hindsight
    assert [h["evicted"] for h in hook["history"]] == [0, 1]
    buf = hook["buffer"]
    assert buf["lengths"][-2:] == [h["env_steps"] for h in hook["history"]]
    assert len(buf["lengths"]) == 5 and sum(buf["lengths"]) == buf["data"]["observation"].shape[0]
    last = buf["lengths"][-1]
    reward = buf["data"]["next"]["reward"][-last:].double().squeeze(-1)
    rtg = buf["data"]["return_to_go"][-last:].double().squeeze(-1)
    assert torch.allclose(rtg, reward.flip(0).cumsum(0).flip(0).to(rtg.dtype), atol=1e-4)
    assert load_agent(out["final"]).step == 34


def test_online_odt_baseline_no_dropping(tiny_dataset_root, tmp_path):
    out = train_run(_cfg(tiny_dataset_root, method="dt"), tmp_path / "odt", progress=False)
    assert out["online"]["drop_rate"] == 0.0
    hook = _online_hook_state(load_checkpoint(out["checkpoint"]))
    assert all(h["dropped_fraction"] == 0.0 for h in hook["history"])
    assert load_checkpoint(out["offline"])["step"] == 20 and load_checkpoint(out["final"])["step"] == 24
    assert load_checkpoint(out["main"])["step"] == 20  # main.pt is the offline model, not the online one


def test_online_resume_equals_uninterrupted(tiny_dataset_root, tmp_path, monkeypatch):
    ref = train_run(_cfg(tiny_dataset_root, checkpoint_every=1), tmp_path / "ref", progress=False)
    real_step = OfflineTrainer.next_batch
    fired = {"done": False}

    def interrupting(self):
        if self.step == 31 and not fired["done"]:  # between two updates of the first collection
            fired["done"] = True
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(OfflineTrainer, "next_batch", interrupting)
    part = train_run(_cfg(tiny_dataset_root, checkpoint_every=1), tmp_path / "part", progress=False)
    assert part.get("interrupted")
    assert load_checkpoint(part["checkpoint"])["trainer"]["stage"] == "online"
    resumed = train_run(_cfg(tiny_dataset_root, checkpoint_every=1), tmp_path / "part", resume=True, progress=False)
    assert _state_equal(load_checkpoint(ref["final"])["policy_state"], load_checkpoint(resumed["final"])["policy_state"])
    a = _online_hook_state(load_checkpoint(ref["checkpoint"]))["history"]
    b = _online_hook_state(load_checkpoint(resumed["checkpoint"]))["history"]
    assert a == b


def test_online_bad_inputs(tiny_dataset_root, tmp_path):
    for bad in (0, -3):
        with pytest.raises(ValueError, match="online_steps must be a positive"):
            RunConfig(online_steps=bad)
    with pytest.raises(ValueError, match="online_target_return .* must be positive"):
        RunConfig(online_steps=10, online_target_return=-100.0)
    with pytest.raises(ValueError, match=r"online stage \(online_steps\) needs a method that supports one \(defog, dt\), got method 'td3bc'"):
        RunConfig(online_steps=10, method="td3bc")
    # online + Atari: refused at config time, before any data is loaded
    with pytest.raises(ValueError, match="online stage .* not supported for atari envs"):
        get_preset("breakout-expert-small", online_steps=10)
    with pytest.raises(ValueError, match="online stage .* not supported for atari envs .*'breakout'"):
        RunConfig(online_steps=10, online_env="breakout")
    # an env whose spaces differ from the dataset's: stops before any training step
    with pytest.raises(ValueError, match=r"observation shape \(17,\).*\(11,\)"):
        train_run(_cfg(tiny_dataset_root, online_env="halfcheetah"), tmp_path / "cheetah", progress=False)
    assert not (tmp_path / "cheetah" / "checkpoint.pt").exists()
    # a computed target that is not positive (scale times the best offline return)
    from torchrl_defog.trainers.online import online_target_return

    data = _traj(5, -1.0)
    data.set("episode", torch.zeros(5, dtype=torch.long))
    with pytest.raises(ValueError, match="must be positive"):
        online_target_return(data, 2.0)


def test_cli_online_steps_errors(tmp_path):
    cmd = [sys.executable, "-m", "torchrl_defog.cli", "train", "--preset", "tiny", "--out", str(tmp_path / "x")]
    for extra in (["--online-steps", "0"], ["--online-steps", "5", "--online-target-return", "-1"]):
        r = subprocess.run(cmd + extra, capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        assert "defog train: error:" in r.stderr and "online" in r.stderr


def test_ondefog_example_runs(tiny_dataset_root):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parents[2] / "examples" / "ondefog_mujoco.py"
    spec = importlib.util.spec_from_file_location("ondefog_mujoco_example", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve annotations through it
    spec.loader.exec_module(mod)
    out = mod.main(["--level", "medium", "--data-root", str(tiny_dataset_root), "--steps", "4",
                    "--online-iters", "2", "--updates-per-iter", "2", "--batch-size", "4", "--hidden", "16",
                    "--n-layer", "1", "--context-len", "5", "--eval-rates", "0,0.8", "--eval-episodes", "1",
                    "--max-steps", "20"])
    assert [r["drop_rate"] for r in out["after"].summary()] == [0.0, 0.8]
    assert 2 <= out["env_steps"] <= 40
