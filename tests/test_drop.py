import math

import pytest
import torch
from hypothesis import given, settings, strategies as st

from torchrl_defog.drop import (
    BernoulliDrop,
    LinearDropRate,
    MarkovDrop,
    as_drop_process,
    as_drop_schedule,
    counter_uniform,
    drop_spans,
    last_kept_index,
)


def _starts(lengths):
    start = torch.zeros(sum(lengths), dtype=torch.bool)
    pos = 0
    for n in lengths:
        start[pos] = True
        pos += n
    return start


def test_spans_exact_small_case():
    dropped = torch.tensor([False, True, True, False, True])
    assert drop_spans(dropped).tolist() == [0, 1, 2, 0, 1]
    assert last_kept_index(dropped).tolist() == [0, 0, 0, 3, 3]


def test_spans_reset_at_trajectory_start():
    dropped = torch.tensor([False, True, True, True, True])
    start = torch.tensor([True, False, False, True, False])
    assert drop_spans(dropped, start).tolist() == [0, 1, 2, 0, 1]


@settings(max_examples=200, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 30), min_size=1, max_size=8),
    data=st.data(),
)
def test_spans_property(lengths, data):
    start = _starts(lengths)
    n = int(start.numel())
    dropped = torch.tensor(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    spans = drop_spans(dropped, start)
    # reference: a plain loop
    expected = []
    for i in range(n):
        if start[i] or not dropped[i]:
            expected.append(0)
        else:
            expected.append(expected[-1] + 1)
    assert spans.tolist() == expected
    assert spans.dtype == torch.int64
    # never crosses a trajectory start
    src = torch.arange(n) - spans
    traj_id = start.long().cumsum(0)
    assert torch.equal(traj_id[src], traj_id)


@settings(max_examples=100, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 40), min_size=1, max_size=6),
    p_kd=st.floats(0, 1),
    p_dd=st.floats(0, 1),
    seed=st.integers(0, 2**31),
)
def test_markov_vectorised_equals_sequential(lengths, p_kd, p_dd, seed):
    proc = MarkovDrop(p_kd, p_dd)
    start = _starts(lengths)
    u = torch.rand(start.shape, generator=torch.Generator().manual_seed(seed))
    fast = proc._sequence_from_uniform(start, u)
    prev = torch.tensor(False)
    slow = []
    for i in range(start.numel()):
        if start[i]:
            d = torch.tensor(False)
        else:
            d = proc.step(prev, u[i])
        slow.append(bool(d))
        prev = d
    assert fast.tolist() == slow


@pytest.mark.parametrize("p", [0.0, 0.3, 0.8, 1.0])
def test_bernoulli_mask_rate(p):
    start = _starts([1000] * 50)
    mask = BernoulliDrop(p).sample_mask(start, torch.Generator().manual_seed(1))
    assert not mask[start].any()
    assert abs(mask[~start].float().mean().item() - p) < 0.01


def test_markov_bursts():
    proc = MarkovDrop(0.1, 0.8)
    start = _starts([200_000])
    mask = proc.sample_mask(start, torch.Generator().manual_seed(0))
    assert abs(mask.float().mean().item() - proc.drop_rate) < 0.01
    # mean burst length of dropped runs
    m = mask.int()
    run_starts = ((m[1:] == 1) & (m[:-1] == 0)).sum().item()
    assert abs(m.sum().item() / run_starts - proc.mean_burst_length) < 0.2
    assert math.isclose(proc.mean_burst_length, 5.0)


def test_markov_equal_probs_is_bernoulli_rate():
    assert math.isclose(MarkovDrop(0.4, 0.4).drop_rate, 0.4)


def test_mask_reproducible_and_global_rng_untouched():
    start = _starts([100, 50])
    torch.manual_seed(0)
    before = torch.random.get_rng_state()
    a = BernoulliDrop(0.5).sample_mask(start, torch.Generator().manual_seed(3))
    b = BernoulliDrop(0.5).sample_mask(start, torch.Generator().manual_seed(3))
    assert torch.equal(a, b)
    assert torch.equal(before, torch.random.get_rng_state())


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan")])
def test_bad_rates(bad):
    with pytest.raises(ValueError, match="drop_rate"):
        as_drop_process(bad)
    with pytest.raises(ValueError, match="p_keep_to_drop"):
        MarkovDrop(bad, 0.5)


def test_bad_process_type():
    with pytest.raises(TypeError, match="DropProcess"):
        as_drop_process(process=0.5)


def test_empty_mask_errors():
    with pytest.raises(ValueError, match="empty"):
        BernoulliDrop(0.5).sample_mask(torch.zeros(0, dtype=torch.bool))


def test_counter_uniform_properties():
    u = counter_uniform(0, torch.arange(4)[:, None], torch.arange(50_000)[None, :])
    assert u.shape == (4, 50_000)
    assert 0.0 <= u.min().item() and u.max().item() < 1.0
    assert abs(u.mean().item() - 0.5) < 0.01
    # pure function of its arguments, streams differ
    assert torch.equal(u[2], counter_uniform(0, 2, torch.arange(50_000)))
    assert not torch.equal(u[0], u[1])
    assert not torch.equal(u[0], counter_uniform(1, 0, torch.arange(50_000)))


def test_schedules():
    s = LinearDropRate(0.0, 0.8, 4)
    assert [round(s(i).p, 2) for i in range(6)] == [0.0, 0.2, 0.4, 0.6, 0.8, 0.8]
    c = as_drop_schedule(0.3)
    assert c(100).drop_rate == 0.3
    with pytest.raises(ValueError, match="n_updates"):
        LinearDropRate(0.0, 0.5, 0)
