"""FrameDropSampler: windows, drop mask, spans, re-draw cadence, schedules, bad input."""
import math

import pytest
import torch
from hypothesis import given, settings, strategies as st
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage

from torchrl_defog import BernoulliDrop, LinearDropRate, MarkovDrop
from torchrl_defog.data import (
    FrameDropSampler,
    FrameDropStorage,
    TrajectoryIndex,
    add_trajectory_keys,
    make_defog_buffer,
)

MASK = ("collector", "mask")


def index_coded(lengths, obs_dim=2, with_keys=True):
    """A dataset whose values encode the transition index i.

    observation = i (every feature), return_to_go = 10 i, action = -i, next observation = i + 1,
    reward = 1.
    """
    lengths = torch.as_tensor(lengths)
    n = int(lengths.sum())
    i = torch.arange(n, dtype=torch.float32).unsqueeze(-1)
    last = torch.zeros(n, 1, dtype=torch.bool)
    last[lengths.cumsum(0) - 1] = True
    td = TensorDict(
        {
            "observation": i.expand(n, obs_dim).clone(),
            "action": -i,
            "episode": torch.repeat_interleave(torch.arange(len(lengths)), lengths),
            ("next", "observation"): (i + 1).expand(n, obs_dim).clone(),
            ("next", "reward"): torch.ones(n, 1),
            ("next", "done"): last,
            ("next", "terminated"): last.clone(),
            ("next", "truncated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )
    if with_keys:
        td["return_to_go"] = 10 * i
    return td


def check_batch(batch, sampler, context_len, current_mask=True):
    """Every invariant of a frame-dropped batch of an index-coded dataset.

    ``current_mask=False`` skips comparing spans with the sampler's current mask (a prefetched
    batch may have been drawn under the previous one).
    """
    traj = sampler.trajectories
    mask = batch[MASK]
    index = batch["index"]
    span = batch["drop_span"].squeeze(-1)
    assert batch.shape == mask.shape == index.shape
    assert batch.shape[1] == context_len
    assert mask.dtype == torch.bool and span.dtype == torch.int64
    assert batch["drop_span"].shape[-1] == 1 and batch["timestep"].shape[-1] == 1
    # right padding: a prefix of real steps, at least one
    n_valid = mask.sum(1)
    assert (n_valid >= 1).all()
    assert (mask == (torch.arange(context_len) < n_valid.unsqueeze(1))).all()
    v = mask
    iv, sv = index[v], span[v]
    read = iv - sv
    assert (batch["observation"][v] == read.unsqueeze(-1).float()).all()
    assert (batch["return_to_go"][v].squeeze(-1) == 10 * read.float()).all()
    assert (batch["action"][v].squeeze(-1) == -iv.float()).all()
    assert (batch["timestep"][v].squeeze(-1) == iv - traj.start_of[iv]).all()
    assert (batch["next", "observation"][v] == (iv + 1).unsqueeze(-1).float()).all()
    if current_mask:
        assert (sv == sampler.drop_span[iv]).all()
    assert (sv[traj.traj_start[iv]] == 0).all()  # span 0 at trajectory starts
    assert (read >= traj.start_of[iv]).all()  # never crosses a start
    assert (batch["frame_dropped"].squeeze(-1)[v] == (sv > 0)).all()
    # windows are consecutive steps of one trajectory
    first = index[:, 0]
    assert (index[v] == (first.unsqueeze(1) + torch.arange(context_len))[v]).all()
    assert (traj.start_of[index[v]] == traj.start_of[first].unsqueeze(1).expand_as(index)[v]).all()
    # padding is zeros, span 0
    pad = ~mask
    if pad.any():
        assert (span[pad] == 0).all()
        assert (batch["observation"][pad] == 0).all()
        assert (batch["action"][pad] == 0).all()
        assert (batch["return_to_go"][pad] == 0).all()


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 40), min_size=1, max_size=6),
    rate=st.sampled_from([0.0, 0.3, 0.8, 1.0]),
    context_len=st.integers(1, 12),
    length_weighted=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_index_coded_batches(lengths, rate, context_len, length_weighted, seed):
    context_len = min(context_len, max(lengths))
    data = index_coded(lengths)
    rb = make_defog_buffer(
        data, context_len=context_len, batch_size=16, drop_rate=rate,
        length_weighted=length_weighted, update_interval=2, seed=seed,
    )
    for _ in range(3):
        check_batch(rb.sample(), rb.sampler, context_len)


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(1, 30), min_size=1, max_size=8), seed=st.integers(0, 2**31))
def test_span_matches_reference_loop(lengths, seed):
    rb = make_defog_buffer(index_coded(lengths), context_len=1, batch_size=1, drop_rate=0.5, seed=seed)
    rb.sample()
    s = rb.sampler
    dropped, spans, start = s.drop_mask, s.drop_span, s.trajectories.traj_start
    expected = []
    for i in range(len(dropped)):
        expected.append(0 if (start[i] or not dropped[i]) else expected[-1] + 1)
    assert spans.tolist() == expected
    assert not dropped[start].any()


def test_exact_small_case_spans_and_reads():
    # K D D K D | K D : spans 0 1 2 0 1 | 0 1
    data = index_coded([5, 2])
    rb = make_defog_buffer(data, context_len=5, batch_size=1, drop_rate=0.0, seed=0)
    rb.sample()
    s = rb.sampler
    s.set_drop_mask(torch.tensor([True, True, True, False, True, False, True]))
    assert s.drop_mask.tolist() == [False, True, True, False, True, False, True]  # starts kept
    assert s.drop_span.tolist() == [0, 1, 2, 0, 1, 0, 1]
    out = rb.storage[torch.arange(7)]
    assert out["observation"][:, 0].tolist() == [0, 0, 0, 3, 3, 5, 5]
    assert out["return_to_go"][:, 0].tolist() == [0, 0, 0, 30, 30, 50, 50]
    assert out["action"][:, 0].tolist() == [-i for i in range(7)]
    assert rb.storage[:]["observation"][:, 0].tolist() == list(range(7))  # raw view


def test_every_transition_ends_a_window():
    lengths = [1, 3, 9, 4]
    rb = make_defog_buffer(index_coded(lengths), context_len=4, batch_size=512, seed=0)
    batch = rb.sample()
    mask = batch[MASK]
    last = batch["index"].gather(1, (mask.sum(1) - 1).unsqueeze(1)).squeeze(1)
    assert set(last.tolist()) == set(range(sum(lengths)))
    # a window ending at step t of its trajectory holds min(t + 1, K) steps
    t = batch["timestep"].squeeze(-1).gather(1, (mask.sum(1) - 1).unsqueeze(1)).squeeze(1)
    assert (mask.sum(1) == torch.clamp(t + 1, max=4)).all()


@pytest.mark.parametrize("length_weighted,expected", [(True, 0.9), (False, 0.5)])
def test_trajectory_weighting(length_weighted, expected):
    rb = make_defog_buffer(
        index_coded([10, 90]), context_len=3, batch_size=20000, length_weighted=length_weighted, seed=1
    )
    batch = rb.sample()
    frac = (batch["episode"][:, 0] == 1).float().mean().item()
    assert abs(frac - expected) < 0.02


def test_windows_ending_uniform_within_trajectory():
    rb = make_defog_buffer(index_coded([10, 90]), context_len=3, batch_size=40000,
                           length_weighted=False, seed=2)
    batch = rb.sample()
    last = batch["index"].gather(1, (batch[MASK].sum(1) - 1).unsqueeze(1)).squeeze(1)
    counts = torch.bincount(last, minlength=100).float()
    # trajectory 0 (10 steps) gets half the windows, 1/20 per step; trajectory 1: 1/180 per step
    assert torch.allclose(counts[:10] / 40000, torch.full((10,), 0.05), atol=0.01)
    assert torch.allclose(counts[10:] / 40000, torch.full((90,), 1 / 180), atol=0.004)


def test_redraw_cadence():
    rb = make_defog_buffer(index_coded([50] * 4), context_len=5, batch_size=2, drop_rate=0.5,
                           update_interval=3, seed=0)
    draws, masks = [], []
    for _ in range(10):
        rb.sample()
        draws.append(rb.sampler.num_draws)
        masks.append(rb.sampler.drop_mask)
    assert draws == [1, 1, 1, 2, 2, 2, 3, 3, 3, 4]
    for b in range(1, 10):
        same = masks[b] is masks[b - 1]
        assert same == (draws[b] == draws[b - 1])
        if not same:
            assert not torch.equal(masks[b], masks[b - 1])  # 200 draws at p=0.5: differs
    assert rb.sampler.num_batches == 10


@pytest.mark.parametrize("kwargs", [dict(fixed_mask=True), dict(update_interval=None)])
def test_fixed_mask(kwargs):
    rb = make_defog_buffer(index_coded([50] * 4), context_len=5, batch_size=2, drop_rate=0.5,
                           seed=0, **kwargs)
    rb.sample()
    mask = rb.sampler.drop_mask
    for _ in range(20):
        rb.sample()
    assert rb.sampler.num_draws == 1 and rb.sampler.drop_mask is mask


def test_stage_changes_without_rebuilding():
    rb = make_defog_buffer(index_coded([400] * 5), context_len=5, batch_size=2, drop_rate=0.2,
                           update_interval=100, seed=0)
    rb.sample()
    assert rb.sampler.process == BernoulliDrop(0.2)
    rb.sampler.set_drop_rate(0.9)
    rb.sample()
    assert rb.sampler.num_draws == 2 and rb.sampler.process == BernoulliDrop(0.9)
    rb.sampler.set_process(MarkovDrop(0.2, 0.9))
    rb.sampler.set_update_interval(2)
    rb.sample()
    assert rb.sampler.num_draws == 3 and isinstance(rb.sampler.process, MarkovDrop)
    rb.sample()
    rb.sample()
    assert rb.sampler.num_draws == 4
    rb.storage.set_placeholder("zeros")
    batch = rb.sample()
    dropped = batch["frame_dropped"].squeeze(-1) & batch[MASK]
    assert dropped.any() and (batch["observation"][dropped] == 0).all()


def test_linear_schedule_advances_per_draw():
    rb = make_defog_buffer(index_coded([100] * 3), context_len=2, batch_size=1,
                           drop_rate=LinearDropRate(0.0, 0.8, 4), update_interval=1, seed=0)
    rates = []
    for _ in range(6):
        rb.sample()
        rates.append(round(rb.sampler.process.drop_rate, 6))
    assert rates == [0.0, 0.2, 0.4, 0.6, 0.8, 0.8]


def test_empirical_drop_fraction_bernoulli():
    rb = make_defog_buffer(index_coded([1000] * 100, obs_dim=1), context_len=2, batch_size=1,
                           drop_rate=0.7, seed=3)
    rb.sample()
    s = rb.sampler
    inner = ~s.trajectories.traj_start
    assert abs(s.drop_mask[inner].float().mean().item() - 0.7) < 0.01
    assert not s.drop_mask[s.trajectories.traj_start].any()


def test_markov_bursts():
    proc = MarkovDrop(0.2, 0.9)
    rb = make_defog_buffer(index_coded([20000] * 10, obs_dim=1), context_len=2, batch_size=1,
                           process=proc, seed=4)
    rb.sample()
    d = rb.sampler.drop_mask
    assert abs(d.float().mean().item() - proc.drop_rate) < 0.02
    # burst lengths: runs of consecutive drops (trajectories are long: edge effects are tiny)
    x = torch.cat([torch.tensor([False]), d, torch.tensor([False])]).int()
    starts = (x[1:] - x[:-1] == 1).nonzero().squeeze(1)
    ends = (x[1:] - x[:-1] == -1).nonzero().squeeze(1)
    mean_burst = (ends - starts).float().mean().item()
    assert abs(mean_burst - proc.mean_burst_length) < 0.5
    assert abs(mean_burst - BernoulliDrop(proc.drop_rate).mean_burst_length) > 5  # not Bernoulli


def test_plain_storage_reports_mask_and_spans():
    data = add_trajectory_keys(index_coded([7, 9]))
    sampler = FrameDropSampler(4, drop_rate=0.8, seed=0)
    rb = TensorDictReplayBuffer(storage=TensorStorage(data), sampler=sampler, batch_size=8)
    batch = rb.sample()
    span = batch["drop_span"].squeeze(-1)
    assert (span[batch[MASK]] == sampler.drop_span[batch["index"][batch[MASK]]]).all()
    # the plain storage reads true observations: only FrameDropStorage replaces them
    assert (batch["observation"][..., 0] == batch["index"].float()).all()


def test_trajectory_index_from_done_flags_matches_episode_ids():
    data = index_coded([3, 1, 5])
    from_ids = TrajectoryIndex.from_data(data)
    from_done = TrajectoryIndex.from_data(data.exclude("episode"))
    assert torch.equal(from_ids.traj_start, from_done.traj_start)
    assert from_ids.lengths.tolist() == [3, 1, 5]
    assert from_ids.end_of.tolist() == [2, 2, 2, 3, 8, 8, 8, 8, 8]


def test_missing_timestep_and_return_to_go_are_computed():
    data = index_coded([3, 2], with_keys=False)
    data["next", "reward"] = torch.tensor([[1.0], [2.0], [3.0], [4.0], [5.0]])
    out = add_trajectory_keys(data)
    assert out["timestep"].squeeze(-1).tolist() == [0, 1, 2, 0, 1]
    assert out["return_to_go"].squeeze(-1).tolist() == [6.0, 5.0, 3.0, 9.0, 5.0]
    assert out["timestep"].dtype == torch.int64 and out["return_to_go"].dtype == torch.float32
    assert "timestep" not in data.keys()  # the input is left alone
    rb = make_defog_buffer(data, context_len=2, batch_size=4, seed=0)
    assert rb.sample()["return_to_go"].shape == (4, 2, 1)


@pytest.mark.parametrize(
    "kwargs,error,match",
    [
        (dict(drop_rate=1.5), ValueError, "drop_rate"),
        (dict(drop_rate=-0.1), ValueError, "drop_rate"),
        (dict(drop_rate=math.nan), ValueError, "drop_rate"),
        (dict(context_len=0), ValueError, "context_len"),
        (dict(context_len=13), ValueError, "longest: 12"),
        (dict(update_interval=0), ValueError, "update_interval"),
        (dict(drop_rate=0.5, process=BernoulliDrop(0.5)), ValueError, "not both"),
        (dict(process=0.5), TypeError, "DropProcess"),
        (dict(placeholder="mean"), ValueError, "placeholder"),
        (dict(noise_scale=-1.0, placeholder="noise"), ValueError, "noise_scale"),
    ],
)
def test_bad_arguments(kwargs, error, match):
    kwargs = {"context_len": 4, "batch_size": 2, **kwargs}
    with pytest.raises(error, match=match):
        make_defog_buffer(index_coded([5, 12]), **kwargs)


def test_bad_data():
    with pytest.raises(ValueError, match="empty"):
        make_defog_buffer(index_coded([3])[:0], context_len=1, batch_size=1)
    no_ids = index_coded([3]).exclude("episode", ("next", "done"), ("next", "terminated"), ("next", "truncated"))
    with pytest.raises(KeyError, match="neither a trajectory id"):
        make_defog_buffer(no_ids, context_len=1, batch_size=1)
    with pytest.raises(ValueError, match="flat TensorDict"):
        make_defog_buffer(index_coded([4]).reshape(2, 2), context_len=1, batch_size=1)
    with pytest.raises(KeyError, match="observation"):
        make_defog_buffer(index_coded([4]).exclude("observation"), context_len=1, batch_size=1)
    with pytest.raises(KeyError, match="reward"):
        make_defog_buffer(index_coded([4], with_keys=False).exclude(("next", "reward")),
                          context_len=1, batch_size=1)
    with pytest.raises(TypeError, match="TensorDict"):
        make_defog_buffer(torch.zeros(3), context_len=1, batch_size=1)


def test_sampler_rejects_foreign_storage():
    from torchrl.data import ListStorage

    sampler = FrameDropSampler(2)
    with pytest.raises(TypeError, match="TensorStorage"):
        sampler.sample(ListStorage(3), 1)


def test_storage_foreign_index_gets_dropped_view():
    rb = make_defog_buffer(index_coded([6, 6]), context_len=2, batch_size=1, drop_rate=1.0, seed=0)
    assert rb.storage[torch.arange(12)]["observation"][:, 0].tolist() == list(range(12))  # no mask yet
    rb.sample()
    out = rb.storage[torch.arange(12)]
    assert out["observation"][:, 0].tolist() == [0] * 6 + [6] * 6  # everything but starts dropped
    assert out["drop_span"].squeeze(-1).tolist() == list(range(6)) * 2
    assert isinstance(rb.storage, FrameDropStorage)
