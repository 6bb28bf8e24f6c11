"""examples/torchrl_odt_drop_in.py: TorchRL's online_dt.py layout with DeFog in it and an online
phase on TorchRL's Trainer, at tiny size and drop 0 and 0.8: drop spans reach the model in
training, evaluation and collection; the online buffer holds true frames in the offline data's
reward units."""
import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

PATH = Path(__file__).parents[1] / "examples" / "torchrl_odt_drop_in.py"


@pytest.fixture(scope="module")
def ex():
    spec = importlib.util.spec_from_file_location("torchrl_odt_drop_in", PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _cfg(ex, root, tmp, **kw):
    base = dict(dataset_root=str(root), out=str(tmp), pretrain_gradient_steps=4, batch_size=4, n_embd=16,
                n_layer=1, stacked_frames=5, warmup_steps=2, eval_steps=15, eval_episodes=1, pretrain_log_interval=0,
                online_frames=60, frames_per_batch=30, max_frames_per_traj=25, optim_steps_per_batch=2,
                online_seed_trajectories=3, eval_every=2)
    return ex.Config(**{**base, **kw})


@pytest.mark.parametrize("drop_rate", [0.0, 0.8])
def test_pretrains_collects_and_trains_online(ex, tiny_dataset_root, tmp_path, monkeypatch, drop_rate):
    from torchrl_defog.data.trajectory_buffer import TrajectoryReplayBuffer

    extended = []
    real_extend = TrajectoryReplayBuffer.extend

    def spy(self, trajectories):
        if not isinstance(trajectories, list):  # a collector's batch, as ReplayBufferTrainer hands it
            extended.append(trajectories.clone())
        return real_extend(self, trajectories)

    monkeypatch.setattr(TrajectoryReplayBuffer, "extend", spy)
    cfg = _cfg(ex, tiny_dataset_root, tmp_path, drop_rate=drop_rate)
    out = ex.main(cfg)
    assert list(out["returns"]) == [0.0, 0.8] and all(math.isfinite(r) for r in out["returns"].values())
    assert out["optim_steps"] == 4  # 2 collections of 30 frames, 2 steps each
    spans = out["spans"]
    # evaluation at test rate 0.8 always sees drops; training and collection at the train-time rate
    assert spans["evaluation"] > 0
    if drop_rate > 0:
        assert spans["training"] > 0 and spans["collection"] > 0 and spans["pretrain"] > 0
    else:
        assert spans["training"] == 0 and spans["collection"] == 0 and spans["pretrain"] == 0
    # the online buffer: the seed trajectories, then the collected ones, in true frames
    buffer = out["online_buffer"]
    assert len(extended) == 2 and buffer.num_trajectories > 3
    collected = [buffer.trajectory(i) for i in range(3, buffer.num_trajectories)]
    stored = torch.cat([t["observation"] for t in collected])
    true = torch.cat([b["true_observation"] for b in extended])
    assert torch.equal(stored, true)
    if drop_rate > 0:  # the link held frames: the collector's observation repeats, the stored one does not
        dropped = torch.cat([b["frame_dropped"] for b in extended]).reshape(-1)
        assert dropped.any()
    # raw rewards, the offline data's units (the collector's are RewardScaling(0.001)'d)
    online_reward = torch.cat([t["next", "reward"] for t in collected]).abs().mean()
    assert buffer.reward_scale > 0.1 and buffer.reward_scale / 100 < float(online_reward) < buffer.reward_scale * 100
    assert (tmp_path / "online_checkpoint.pt").exists()


def test_without_the_reward_fix_the_online_buffer_refuses_scaled_rewards(ex, tiny_dataset_root, tmp_path):
    cfg = _cfg(ex, tiny_dataset_root, tmp_path, drop_rate=0.8)
    _, obs_loc, obs_std, data = ex.make_offline_replay_buffer(cfg)
    buffer = ex.make_online_replay_buffer(cfg, data, obs_loc, obs_std)
    env = ex.make_env(cfg, obs_loc, obs_std, drop_rate=0.8, seed=1, train=True)
    batch = env.rollout(40, break_when_any_done=False)  # random actions: RewardScaling'd rewards
    with pytest.raises(ValueError, match="another scale"):
        buffer.extend(batch)


def test_a_policy_fed_no_spans_is_refused(ex, tiny_dataset_root, tmp_path):
    cfg = _cfg(ex, tiny_dataset_root, tmp_path)
    _, actor = ex.make_odt_model(cfg, 11, 3)
    env = ex.make_env(cfg, torch.zeros(11), torch.ones(11), drop_rate=0.5, seed=0)
    td = env.reset().exclude("drop_span_cat")
    with pytest.raises(KeyError, match="drop_span_cat"):
        actor(td)
