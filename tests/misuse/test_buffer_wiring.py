"""Misuse: wiring the package's buffers into TorchRL's ReplayBufferTrainer and online loop wrongly."""
from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torchrl.trainers import ReplayBufferTrainer

from torchrl_defog.data import make_defog_buffer
from torchrl_defog.data.trajectory_buffer import TrajectoryReplayBuffer


def _data(n=200, reward=1.0):
    return TensorDict({
        "observation": torch.randn(n, 4), "action": torch.rand(n, 2) * 2 - 1, "episode": torch.arange(n) // 50,
        ("next", "observation"): torch.randn(n, 4), ("next", "reward"): torch.full((n, 1), reward),
        ("next", "done"): (torch.arange(n) % 50 == 49).unsqueeze(-1),
    }, [n])


def _collected(n=30, reward=1.0, dropped=False):
    td = _data(n, reward).exclude("episode")
    td["frame_dropped"] = torch.zeros(n, 1, dtype=torch.bool)
    td["frame_dropped"][3] = dropped
    return td


def test_replay_buffer_trainer_over_the_offline_buffer():
    rb = make_defog_buffer(_data(), context_len=5, batch_size=4, drop_rate=0.5, seed=0)
    with pytest.raises(RuntimeError) as err:
        ReplayBufferTrainer(rb, batch_size=4).extend(_collected())
    assert str(err.value) == (
        "make_defog_buffer's buffer is the offline dataset and read-only by design (its drop mask and trajectory "
        "index cover the dataset as loaded), so it cannot take collected data (as TorchRL's ReplayBufferTrainer "
        "extends its buffer); for online data use torchrl_defog.data.trajectory_buffer.TrajectoryReplayBuffer, which "
        "ReplayBufferTrainer extends with a collector's batches and which samples the same frame-dropped windows")


def test_online_rewards_scaled_by_the_env_short_trajectory_included():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    rb.extend([_collected(40, reward=3.0)])  # the offline seed, raw rewards
    with pytest.raises(ValueError) as err:  # a collector batch through RewardScaling(0.05), 8 steps
        ReplayBufferTrainer(rb, batch_size=2).extend(_collected(8, reward=0.15))
    assert str(err.value) == (
        "TrajectoryReplayBuffer: these trajectories' rewards are on another scale (mean |reward| 0.15 per step over 8 "
        "steps, 0.05x the 3 recorded from the data the buffer was seeded with; reward_scale_tolerance=10): an env "
        "transform such as RewardScaling scales them; store the env's raw rewards (or pass "
        "reward_scale_tolerance=None for data of a much lower level)")


def test_online_returns_of_another_level_pass():
    """Documented: a policy that earns less per episode (shorter episodes, less reward per step
    within the tolerance factor) is not mistaken for a scaled env."""
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    rb.extend([_collected(200, reward=3.0)])  # return 600
    rb.extend([_collected(6, reward=0.4)])  # return 2.4, 7.5x less per step
    assert rb.num_trajectories == 2 and rb.returns().tolist() == pytest.approx([600.0, 2.4])


def test_held_frames_collected_without_the_true_ones():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=2, seed=0)
    with pytest.raises(ValueError) as err:
        ReplayBufferTrainer(rb, batch_size=2).extend(_collected(10, dropped=True))
    assert str(err.value) == (
        "TrajectoryReplayBuffer stores true frames, and this batch holds dropped (held) ones (1 of 10 steps have "
        "frame_dropped): copy the true frame before FrameDropTransform (RenameTransform(['observation'], "
        "['true_observation'], create_copy=True)) and pass true_observation_key='true_observation'")


def test_replay_buffer_trainer_batch_size_other_than_the_buffers():
    rb = TrajectoryReplayBuffer(10, context_len=4, batch_size=5, seed=0)
    rb.extend([_collected(40)])
    with pytest.raises(ValueError) as err:
        ReplayBufferTrainer(rb, batch_size=7).sample(None)
    assert str(err.value) == ("TrajectoryReplayBuffer samples batches of 5 windows (its batch_size), got batch_size=7: "
                              "build it with batch_size=7")


def test_context_len_one_instead_of_the_transition_buffer():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_defog_buffer(_data(), context_len=1, batch_size=4, drop_rate=0.5, seed=0)
    assert [str(w.message) for w in caught if "make_transition_buffer" in str(w.message)] == [
        "make_defog_buffer(context_len=1, drop_next=False): one-step windows whose 'observation' is the held frame "
        "but whose ('next', 'observation') is the true next frame. For a transition loss (IQL, CQL, TD3+BC) use "
        "make_transition_buffer(...) (or drop_next=True), which gives both ends of a transition as the agent sees "
        "them."]
