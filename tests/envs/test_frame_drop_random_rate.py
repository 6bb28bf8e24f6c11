"""FrameDropTransform with a RandomRateDrop: a rate per episode and per sub-env, exact draws."""
from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings, strategies as st
from torchrl.envs import TransformedEnv, check_env_specs

from torchrl_defog import FrameDropTransform, RandomRateDrop
from torchrl_defog.drop import counter_uniform
from torchrl_defog.drop.random_rate import RATE_STREAM_SALT

from ._counting_env import CountingEnv, zero_policy

HELD = ["observation", ("nested", "neg")]


def env_of(lengths, batch, process, seed=5, **kw):
    return TransformedEnv(CountingEnv(lengths, batch), FrameDropTransform(process=process, in_keys=HELD, seed=seed, **kw))


def reference(proc, seed, stream, episode, length):
    """Drops of one episode of a sub-env with default streams, from the documented design: the
    rate is counter_uniform(seed, stream ^ salt, rate_key(counter)), each step's draw
    counter_uniform(seed, stream, counter) against that rate's probabilities."""
    out, prev = [], False
    for step in range(length):
        c = (episode << 32) + step
        u_rate = counter_uniform(seed, stream ^ RATE_STREAM_SALT, proc.rate_key(c))
        p_kd, p_dd = (p.to(torch.float32) for p in proc.probabilities(proc.rate_from_uniform(u_rate)))
        prev = bool(counter_uniform(seed, stream, c) < (p_dd if prev else p_kd))
        out.append(prev)
    return out


@pytest.mark.parametrize("n", [1, 3, 12])  # 1 and 3: Python draws; 12: tensor draws
def test_exact_per_episode_and_sub_env(n):
    proc = RandomRateDrop(0.1, 0.9)
    lengths = [40, 25, 60] * 4
    env = env_of(lengths[:n], [n], proc)
    data = env.rollout(130, zero_policy, break_when_any_done=False)
    dropped = data["next", "frame_dropped"].squeeze(-1).reshape(n, -1)
    for i in range(n):
        length, expected, e = lengths[i], [], 0
        while len(expected) < 130:
            expected += reference(proc, 5, i, e, length)
            e += 1
        assert dropped[i].tolist() == expected[:130], i


def test_rates_differ_between_episodes_and_sub_envs():
    proc = RandomRateDrop(0.0, 1.0)
    env = env_of([400] * 16, [16], proc, seed=2)
    data = env.rollout(800, zero_policy, break_when_any_done=False)
    dropped = data["next", "frame_dropped"].squeeze(-1).float()  # [16, 800]: two episodes each
    rates = torch.stack([dropped[:, 1:400].mean(1), dropped[:, 401:].mean(1)], 1)
    assert rates.min() < 0.2 and rates.max() > 0.8
    assert (rates[:, 0] - rates[:, 1]).abs().max() > 0.3  # a new rate for the second episode
    assert rates.std() > 0.2  # spread as U[0, 1] (std 0.29), not one shared rate


def test_window_redraws_within_an_episode():
    proc = RandomRateDrop(0.0, 1.0, window=100)
    env = env_of([10_000], [1], proc, seed=0)
    dropped = env.rollout(2000, zero_policy, break_when_any_done=False)["next", "frame_dropped"].float().view(-1)
    per_window = dropped.view(20, 100)[:, 1:].mean(1)
    assert per_window.std() > 0.2
    expected = reference(proc, 0, 0, 0, 2000)
    assert dropped.bool().tolist() == expected


def test_check_env_specs_and_mixed_processes():
    from torchrl_defog import BernoulliDrop

    env = env_of([30, 50], [2], [RandomRateDrop(0.2, 0.6, burst_length=3.0), BernoulliDrop(0.0)])
    check_env_specs(env)
    data = env.rollout(60, zero_policy, break_when_any_done=False)
    assert not data["next", "frame_dropped"][1].any()
    assert data["next", "frame_dropped"][0].any()


def test_python_and_tensor_paths_agree():
    proc = RandomRateDrop(0.05, 0.95, window=7, burst_length=2.5)
    for n in (1, 3, 9):
        t = FrameDropTransform(process=proc, seed=-987, stream_ids=list(range(11, 11 + n)))
        t._set_batch_shape(torch.Size([n]))
        tables = t._tables(torch.device("cpu"))
        counter = torch.arange(n, dtype=torch.int64).mul(977).add(3 << 32).unsqueeze(-1)
        span = torch.arange(n, dtype=torch.int64).remainder(3).unsqueeze(-1)
        py, py_span, *_ = t._draw_python(tables, counter, span)
        tens, t_span, *_ = t._draw_tensor(tables, counter, span)
        assert torch.equal(py, tens) and torch.equal(py_span, t_span)


@settings(max_examples=25, deadline=None)
@given(low=st.floats(0, 1), width=st.floats(0, 1), seed=st.integers(0, 2**40), length=st.integers(1, 40))
def test_property_spans_and_starts(low, width, seed, length):
    high = min(1.0, low + width)
    env = env_of([length, length + 3], [2], RandomRateDrop(low, high), seed=seed)
    data = env.rollout(50, zero_policy, break_when_any_done=False)
    span, dropped = data["next", "drop_span"], data["next", "frame_dropped"]
    assert torch.equal(dropped, span > 0)
    # span grows by one on a drop and resets on a delivery, from 0 at every reset frame
    prev = data["drop_span"]
    assert torch.equal(torch.where(dropped, prev + 1, torch.zeros_like(prev)), span)
    assert torch.equal(data["next", "observation"], data["next", "reward"] - span.float())


def test_rate_required_for_a_single_step_draw():
    with pytest.raises(TypeError, match="rate"):
        RandomRateDrop().drop_probability(torch.zeros(3, dtype=torch.bool))
    out = RandomRateDrop().step(torch.zeros(3, dtype=torch.bool), torch.tensor([0.1, 0.5, 0.9]), rate=torch.tensor(0.6))
    assert out.tolist() == [True, True, False]
