"""The replay-buffer side against TorchRL's buffer contract: indexing, generators, transitions."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from torchrl_defog.data import FrameDropSampler, FrameDropStorage, make_defog_buffer, make_transition_buffer

from .test_sampler import index_coded


def _masked_buffer():
    # K D D K D | K D : spans 0 1 2 0 1 | 0 1
    rb = make_defog_buffer(index_coded([5, 2]), context_len=5, batch_size=1, drop_rate=0.0, seed=0)
    rb.sample()
    rb.sampler.set_drop_mask(torch.tensor([True, True, True, False, True, False, True]))
    return rb


def test_indexing_the_buffer_and_its_storage_gives_the_dropped_view():
    rb = _masked_buffer()
    held = [0, 0, 0, 3, 3, 5, 5]
    idx = torch.arange(7)
    for index in (idx, idx.numpy(), idx.tolist()):
        assert rb.storage[index]["observation"][:, 0].tolist() == held
    out = rb[idx]  # TorchRL passes a numpy index to the storage
    assert out["observation"][:, 0].tolist() == held
    assert out["return_to_go"][:, 0].tolist() == [10 * h for h in held]
    assert out["drop_span"].squeeze(-1).tolist() == [0, 1, 2, 0, 1, 0, 1]
    assert out["action"][:, 0].tolist() == [-i for i in range(7)]  # actions stay true
    assert rb[np.array([4, 6])]["observation"][:, 0].tolist() == [3, 5]
    # documented: single integers, slices and boolean masks read the raw dataset
    assert rb[4]["observation"][0].item() == 4
    assert rb.storage[:]["observation"][:, 0].tolist() == list(range(7))
    assert rb.storage[torch.ones(7, dtype=torch.bool)]["observation"][:, 0].tolist() == list(range(7))


def _batches(rb, n=3):
    return [rb.sample()["index"].clone() for _ in range(n)]


def test_replay_buffer_generator_is_honoured():
    data = index_coded([30, 40, 50])

    def buffer(seed, generator=None):
        return TensorDictReplayBuffer(
            storage=FrameDropStorage(data),
            sampler=FrameDropSampler(8, drop_rate=0.5, update_interval=2, seed=seed),
            batch_size=16,
            generator=generator,
        )

    a = buffer(1, torch.Generator().manual_seed(7))
    b = buffer(2, torch.Generator().manual_seed(7))
    c = buffer(1, torch.Generator().manual_seed(8))
    ia, ib, ic = _batches(a), _batches(b), _batches(c)
    assert all(torch.equal(x, y) for x, y in zip(ia, ib))  # the buffer's generator decides
    assert not all(torch.equal(x, y) for x, y in zip(ia, ic))
    assert torch.equal(a.sampler.drop_mask, b.sampler.drop_mask)
    # set_rng later, as TorchRL's samplers take it; no generator keeps the sampler's own seed
    d, e = buffer(3), buffer(3)
    assert all(torch.equal(x, y) for x, y in zip(_batches(d), _batches(e)))
    d.set_rng(torch.Generator().manual_seed(7))
    e.set_rng(torch.Generator().manual_seed(7))
    assert all(torch.equal(x, y) for x, y in zip(_batches(d), _batches(e)))
    # the generator's state is saved with the sampler: a restored buffer continues identically
    state = d.state_dict()
    after = _batches(d)
    f = buffer(4)
    f.load_state_dict(state)
    assert all(torch.equal(x, y) for x, y in zip(after, _batches(f)))
    with pytest.raises(TypeError, match="torch.Generator"):
        a.sampler._rng = np.random.default_rng(0)


def _agent_view(data, dropped):
    """The Random Dropping MDP walked over each trajectory: the frame the agent holds at each step
    (a trajectory's first frame is delivered; a dropped frame repeats the held one)."""
    obs, episode = data["observation"], data["episode"]
    seen = obs.clone()
    for i in range(1, obs.shape[0]):
        if dropped[i] and episode[i] == episode[i - 1]:
            seen[i] = seen[i - 1]
    return seen


def test_transition_buffer_is_what_a_masked_data_agent_sees():
    data = index_coded([15, 1, 30, 4], obs_dim=3)
    rb = make_transition_buffer(data, batch_size=500, drop_rate=0.6, update_interval=None, seed=0)
    batch = rb.sample()
    assert batch.shape == (500,)
    s = rb.sampler
    seen = _agent_view(data, s.drop_mask)
    i = batch["index"]
    assert torch.equal(batch["observation"], seen[i])
    last = s.trajectories.end_of[i] == i  # a trajectory's final next frame counts as delivered
    nxt = (i + 1).clamp_max(len(seen) - 1)
    expected_next = torch.where(last.unsqueeze(-1), data["next", "observation"][i], seen[nxt])
    assert torch.equal(batch["next", "observation"], expected_next)
    # the next frame of transition i is the frame of transition i + 1, as in the lossy env
    same_traj = ~last
    assert torch.equal(batch["next", "observation"][same_traj], seen[i[same_traj] + 1])
    assert torch.equal(batch["action"], data["action"][i]) and torch.equal(batch["next", "reward"], data["next", "reward"][i])
    assert batch["frame_dropped"].any() and batch["next", "frame_dropped"].any() and last.any()
    assert batch["drop_span"].shape == (500, 1) and batch["collector", "mask"].all()
    # TorchRL's TD3BCLoss takes the batch as it is
    from torchrl_defog.trainers.td3bc import make_td3bc_actor, make_td3bc_critic, make_td3bc_loss

    zeros, ones = torch.zeros(3), torch.ones(3)
    actor = make_td3bc_actor(zeros, ones, -torch.ones(1), torch.ones(1), hidden=8)
    loss = make_td3bc_loss(actor, make_td3bc_critic(zeros, ones, 1, hidden=8))
    out = loss(batch)
    assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_qvalue"])


def test_one_step_windows_without_drop_next_warn():
    data = index_coded([10, 10])
    with pytest.warns(UserWarning, match="make_transition_buffer"):
        make_defog_buffer(data, context_len=1, batch_size=4, drop_rate=0.5, seed=0)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_defog_buffer(data, context_len=1, batch_size=4, drop_rate=0.5, drop_next=True, seed=0)
        make_defog_buffer(data, context_len=1, batch_size=4, seed=0)  # nothing dropped: plain data
        make_transition_buffer(data, batch_size=4, drop_rate=0.5, seed=0)
    with pytest.raises(ValueError, match="context_len=1"):
        FrameDropSampler(5, transitions=True)
    with pytest.raises(TypeError, match=r"\['context_len', 'drop_next'\] cannot be set"):
        make_transition_buffer(data, batch_size=4, context_len=2, drop_next=False)


def test_transitions_equal_squeezed_windows():
    # same seed: the transition buffer draws exactly the one-step windows of make_defog_buffer
    data = TensorDict(index_coded([20, 30]).to_dict(), [50])
    a = make_transition_buffer(data, batch_size=32, drop_rate=0.5, update_interval=3, seed=5)
    b = make_defog_buffer(data, context_len=1, batch_size=32, drop_rate=0.5, update_interval=3, seed=5,
                          drop_next=True)
    for _ in range(5):
        x, y = a.sample(), b.sample().squeeze(1)
        for key in y.keys(True, True):
            assert torch.equal(x[key], y[key].reshape(x[key].shape)), key
