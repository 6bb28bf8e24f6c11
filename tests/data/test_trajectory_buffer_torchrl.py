"""The online trajectory buffer as the buffer of TorchRL's ReplayBufferTrainer: a collector's batch
goes in, [B, K] windows come out, true frames only, one reward scale."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import RenameTransform
from torchrl.trainers import ReplayBufferTrainer

from torchrl_defog.data.trajectory_buffer import TrajectoryReplayBuffer


def _traj(length, reward=1.0, obs=None):
    obs = torch.randn(length, 4) if obs is None else obs
    return TensorDict({"observation": obs, "action": torch.zeros(length, 2),
                       ("next", "reward"): torch.full((length, 1), reward),
                       ("next", "done"): torch.zeros(length, 1, dtype=torch.bool)}, [length])


def _collector_batch(reward=1.0, dropped=False):
    """[2, 10]: row 0 holds a whole trajectory of 6 steps then the start of another; row 1 one
    trajectory cut by the batch. traj_ids as TorchRL's collectors write them."""
    obs = torch.arange(20.0).view(2, 10, 1).expand(2, 10, 4).clone()
    done = torch.zeros(2, 10, 1, dtype=torch.bool)
    done[0, 5] = True
    ids = torch.tensor([[0] * 6 + [2] * 4, [1] * 10])
    td = TensorDict({"observation": obs, "action": torch.zeros(2, 10, 2),
                     ("next", "reward"): torch.full((2, 10, 1), reward), ("next", "done"): done,
                     ("collector", "traj_ids"): ids,
                     "frame_dropped": torch.zeros(2, 10, 1, dtype=torch.bool)}, [2, 10])
    if dropped:
        td["frame_dropped"][0, 2] = True
        td["true_observation"] = obs + 100.0
    return td


def test_replay_buffer_trainer_extends_with_a_collector_batch():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=5, drop_rate=0.5, seed=0)
    rb.extend([_traj(12)])  # the offline seed
    hook = ReplayBufferTrainer(rb, batch_size=5)
    hook.extend(_collector_batch())
    assert rb.num_trajectories == 4 and [int(rb.trajectory(i).shape[0]) for i in range(4)] == [12, 6, 4, 10]
    # the trajectories the batch cut end truncated; the whole one ends done and not truncated
    assert bool(rb.trajectory(2)["next", "truncated"][-1]) and not bool(rb.trajectory(1)["next", "truncated"][-1])
    assert rb.trajectory(1)["return_to_go"][0].item() == 6.0  # hindsight over its own rewards
    sample = hook.sample(None)
    assert sample.batch_size == torch.Size([5, 4]) and "drop_span" in sample.keys()
    # flattened as ReplayBufferTrainer(flatten_tensordicts=True) hands it: same trajectories
    flat = TrajectoryReplayBuffer(10, context_len=4, batch_size=5, seed=0)
    ReplayBufferTrainer(flat, flatten_tensordicts=True).extend(_collector_batch())
    assert [int(flat.trajectory(i).shape[0]) for i in range(flat.num_trajectories)] == [6, 4, 10]
    with pytest.raises(ValueError, match="batches of 5 windows"):
        rb.sample(batch_size=7)


def test_held_frames_are_refused_or_converted():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    with pytest.raises(ValueError, match=r"stores true frames, .*1 of 10 steps have frame_dropped.*true_observation_key"):
        rb.extend(_collector_batch(dropped=True))
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0, true_observation_key="true_observation")
    rb.extend(_collector_batch(dropped=True))
    assert float(rb.trajectory(0)["observation"][0, 0]) == 100.0  # the true frames were stored


def test_reward_scale_is_recorded_and_a_scaled_env_refused():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    rb.extend([_traj(30, reward=3.0)])
    assert rb.reward_scale == pytest.approx(3.0)
    rb.extend([_traj(30, reward=0.5)])  # a worse policy, same units
    with pytest.raises(ValueError) as err:
        rb.extend([_traj(30, reward=0.003)])  # RewardScaling(0.001)
    assert "\n" not in str(err.value) and "RewardScaling" in str(err.value) and "0.003" in str(err.value)
    state = rb.state_dict()
    again = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    again.load_state_dict(state)
    assert again.reward_scale == pytest.approx(3.0)
    off = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0, reward_scale_tolerance=None)
    off.extend([_traj(30, reward=3.0)])
    off.extend([_traj(30, reward=0.003)])


def test_reward_scale_on_real_data_catches_a_20x_scale_not_another_return_level(tiny_dataset_root):
    """Seeded with Hopper medium trajectories: a RewardScaling(0.05) batch is refused, short
    trajectories included; trajectories of a random policy (returns 1-2 orders lower, a few steps
    long) and pieces of 5 steps pass."""
    from torchrl_defog.data import load_dataset
    from torchrl_defog.data.trajectory_buffer import top_trajectories
    from torchrl_defog.datasets import generate_dataset

    seed = top_trajectories(load_dataset(tiny_dataset_root / "defog" / "hopper" / "medium-v0"), 3)
    rb = TrajectoryReplayBuffer(50, context_len=4, batch_size=2, seed=0)
    rb.extend(seed)
    ref = float(torch.cat([t["next", "reward"] for t in seed]).abs().mean())
    assert rb.reward_scale == pytest.approx(ref) and 2.0 < ref < 3.5
    random_data = load_dataset(generate_dataset("hopper", "random", steps=200, out=tiny_dataset_root / "rand"))
    worse = top_trajectories(random_data, 5)  # returns of a few tens, not thousands
    assert max(float(t["next", "reward"].sum()) for t in worse) < 0.05 * min(float(t["next", "reward"].sum())
                                                                          for t in seed)
    rb.extend(worse)
    rb.extend([seed[0][:5]])  # a short piece of the seed's own level
    for piece in (seed[1], seed[1][:12], seed[1][:3]):  # long, short, a few steps: RewardScaling(0.05)
        scaled = piece.clone()
        scaled["next", "reward"] = 0.05 * piece["next", "reward"]
        with pytest.raises(ValueError, match=r"^TrajectoryReplayBuffer: these trajectories' rewards are on another "
                                             r"scale \(mean \|reward\| [0-9.]+ per step over \d+ steps, 0\.0[0-9]+x the "
                                             r"[0-9.]+ recorded .*reward_scale_tolerance=10\)"):
            rb.extend([scaled])
    zero = seed[2][:4].clone()
    zero["next", "reward"] = torch.zeros_like(zero["next", "reward"])
    rb.extend([zero])  # rewards all 0: no scale to judge


def test_transform_runs_on_samples():
    rb = TrajectoryReplayBuffer(4, context_len=3, batch_size=2, seed=0, transform=RenameTransform(
        ["observation", "drop_span"], ["observation_cat", "drop_span_cat"]))
    rb.extend([_traj(8)])
    sample = rb.sample()
    assert "observation_cat" in sample.keys() and "drop_span_cat" in sample.keys()
