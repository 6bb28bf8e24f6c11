"""RandomRateDrop on the dataset side: exact small cases, the rate distribution, property tests."""
from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings, strategies as st

from torchrl_defog.drop import (
    RandomRateDrop,
    drop_process_from_state,
    drop_process_to_state,
    drop_spans,
    markov_sequence,
)


def starts(lengths):
    s = torch.zeros(sum(lengths), dtype=torch.bool)
    s[torch.tensor([0] + list(torch.tensor(lengths).cumsum(0)[:-1]))] = True
    return s


def test_exact_small_case_from_the_generator():
    # the documented draw order: one rate per trajectory, then one uniform per transition
    proc = RandomRateDrop(0.2, 0.6)
    start = starts([3, 4])
    mask = proc.sample_mask(start, torch.Generator().manual_seed(7))
    g = torch.Generator().manual_seed(7)
    rates = (0.2 + 0.4 * torch.rand(2, generator=g).double()).float()
    u = torch.rand(7, generator=g)
    expected = u < rates[torch.tensor([0, 0, 0, 1, 1, 1, 1])]
    expected[start] = False
    assert mask.tolist() == expected.tolist()


def test_rate_constant_within_a_trajectory_and_uniform_across():
    lengths = [2000] * 300
    mask = RandomRateDrop(0.1, 0.7).sample_mask(starts(lengths), torch.Generator().manual_seed(0))
    per_traj = mask.view(300, 2000)[:, 1:].float().mean(1)
    # within a trajectory a Bernoulli at one rate: the two halves agree to sampling noise
    halves = mask.view(300, 2000)[:, 1:].float()
    assert (halves[:, :999].mean(1) - halves[:, 1000:].mean(1)).abs().max() < 0.1
    # across trajectories U[0.1, 0.7]: range, mean and spread of a uniform
    assert per_traj.min() > 0.06 and per_traj.max() < 0.74  # 3 sigma of 2000 draws: 0.03
    assert abs(per_traj.mean().item() - 0.4) < 0.03
    assert abs(per_traj.std().item() - 0.6 / math.sqrt(12)) < 0.03
    # a Kolmogorov-Smirnov distance against the uniform's CDF
    cdf = ((per_traj.sort().values - 0.1) / 0.6).clamp(0, 1)
    ks = (cdf - torch.arange(1, 301) / 300).abs().max().item()
    assert ks < 0.1


def test_window_redraws_within_a_trajectory():
    proc = RandomRateDrop(0.0, 1.0, window=500)
    start = starts([5000] * 20)
    seg = proc.segments(start)
    assert seg[:1001].tolist() == [0] * 500 + [1] * 500 + [2]
    assert int(seg[5000]) == 10  # a trajectory starts a new window
    mask = proc.sample_mask(start, torch.Generator().manual_seed(1))
    per_window = mask.view(200, 500)[:, 1:].float().mean(1)
    assert per_window.std() > 0.2


def test_burst_length_and_rate_within():
    proc = RandomRateDrop(0.5, 0.5, burst_length=4.0)
    mask = proc.sample_mask(starts([200_000]), torch.Generator().manual_seed(3))
    assert abs(mask.float().mean().item() - 0.5) < 0.01
    spans = drop_spans(mask)
    ends = mask[:-1] & ~mask[1:]
    assert abs(spans[:-1][ends].float().mean().item() - 4.0) < 0.1
    assert proc.mean_burst_length == 4.0


def test_starts_never_dropped_and_reproducible():
    proc = RandomRateDrop(1.0, 1.0)
    start = starts([1, 5, 3])
    mask = proc.sample_mask(start, torch.Generator().manual_seed(0))
    assert mask.tolist() == [False, False, True, True, True, True, False, True, True]
    a = RandomRateDrop().sample_mask(starts([50] * 9), torch.Generator().manual_seed(4))
    b = RandomRateDrop().sample_mask(starts([50] * 9), torch.Generator().manual_seed(4))
    assert torch.equal(a, b)


@settings(max_examples=60, deadline=None)
@given(lengths=st.lists(st.integers(1, 30), min_size=1, max_size=8), low=st.floats(0, 1), width=st.floats(0, 1),
       window=st.one_of(st.none(), st.integers(1, 10)), burst=st.one_of(st.none(), st.floats(1, 20)),
       seed=st.integers(0, 2**31))
def test_property_spans(lengths, low, width, window, burst, seed):
    proc = RandomRateDrop(low, min(1.0, low + width), window=window, burst_length=burst)
    start = starts(lengths)
    mask = proc.sample_mask(start, torch.Generator().manual_seed(seed))
    assert not mask[start].any()
    span = drop_spans(mask, start)
    # the span counts steps since the last delivered frame, never crossing a trajectory start
    prev = torch.cat([torch.zeros(1, dtype=torch.long), span[:-1]])
    assert torch.equal(span, torch.where(mask, prev + 1, torch.zeros_like(span)))
    assert torch.equal(span == 0, ~mask)


def test_markov_sequence_matches_a_loop_with_changing_probabilities():
    g = torch.Generator().manual_seed(5)
    n = 300
    start = torch.rand(n, generator=g) < 0.05
    start[0] = True
    u, p_kd, p_dd = torch.rand(n, generator=g), torch.rand(n, generator=g), torch.rand(n, generator=g)
    out, prev = [], False
    for t in range(n):
        prev = False if start[t] else bool(u[t] < (p_dd[t] if prev else p_kd[t]))
        out.append(prev)
    assert markov_sequence(start, u, p_kd, p_dd).tolist() == out


def test_state_round_trip_and_bad_input():
    for proc in (RandomRateDrop(), RandomRateDrop(0.1, 0.3, window=20, burst_length=2.0)):
        assert drop_process_from_state(drop_process_to_state(proc)) == proc
    with pytest.raises(ValueError, match="low must be <= high"):
        RandomRateDrop(0.8, 0.2)
    with pytest.raises(ValueError, match="window"):
        RandomRateDrop(window=0)
    with pytest.raises(ValueError, match="burst_length"):
        RandomRateDrop(burst_length=0.5)
    with pytest.raises(ValueError, match="high"):
        RandomRateDrop(0.0, 1.5)
