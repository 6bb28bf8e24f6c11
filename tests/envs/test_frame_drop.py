"""FrameDropTransform: exact semantics on a counting env, the TorchRL transform matrix, RNG design."""
from __future__ import annotations

import copy
import doctest
import functools
import io
import pickle

import pytest
import torch
from hypothesis import given, settings, strategies as st
from torchrl.envs import (
    Compose,
    GymEnv,
    ParallelEnv,
    SerialEnv,
    StepCounter,
    TargetReturn,
    TransformedEnv,
    check_env_specs,
)
from torchrl.data import Categorical, Composite
from torchrl.envs.utils import step_mdp

from torchrl_defog import BernoulliDrop, FrameDropTransform, MarkovDrop
from torchrl_defog.drop import counter_uniform
from torchrl_defog.envs import frame_drop as frame_drop_module

from ._counting_env import CountingEnv, zero_policy

HELD = ["observation", ("nested", "neg")]


def counting(lengths=1000, batch_size=(), **kw):
    kw.setdefault("in_keys", HELD)
    rate = kw.pop("drop_rate", 0.5)
    return TransformedEnv(CountingEnv(lengths, batch_size), FrameDropTransform(rate, **kw))


def reference_drops(seed, stream, counters, p_kd, p_dd=None):
    """The drop pattern the RNG design promises, step by step from counter_uniform."""
    p_dd = p_kd if p_dd is None else p_dd
    u = counter_uniform(seed, stream, torch.as_tensor(counters, dtype=torch.int64))
    p_kd, p_dd = torch.tensor(p_kd, dtype=torch.float32), torch.tensor(p_dd, dtype=torch.float32)
    out, prev = [], False
    for x in u:
        prev = bool(x < (p_dd if prev else p_kd))
        out.append(prev)
    return out


def reference_episodes(seed, stream, length, steps, p_kd, p_dd=None, first_episode=0):
    """Expected drops of a sub-env with default streams over ``steps`` steps of episodes of
    ``length`` steps: episode e draws counters e << 32, (e << 32) + 1, ..."""
    out, e = [], first_episode
    while len(out) < steps:
        out += reference_drops(seed, stream, range(e << 32, (e << 32) + length), p_kd, p_dd)
        e += 1
    return out[:steps]


def rollout(env, steps):
    return env.rollout(steps, zero_policy, break_when_any_done=False)


def as_time_major(data, key):
    """[T] or [B, T] rollout entry -> list (per sub-env) of python lists over time."""
    x = data[key].squeeze(-1)
    if x.ndim == 1:
        x = x.unsqueeze(0)
    return x.tolist()


def check_hold_semantics(data):
    """Invariants of any frame-drop rollout on the counting env (reward of step t is the true t).

    The observed frame is the true one ``drop_span`` steps back, dropped <=> span > 0, root entries
    of step t+1 are the "next" entries of step t unless the env was reset, reset frames are
    delivered, and the nested held entry follows the same hold.
    """
    obs = data["next", "observation"]
    assert torch.equal(obs, data["next", "reward"] - data["next", "drop_span"].float())
    assert torch.equal(data["next", "frame_dropped"], data["next", "drop_span"] > 0)
    assert torch.equal(data["next", "nested", "neg"], -obs)
    done = data["next", "done"][..., :-1, :]
    for key in ["observation", "drop_span", "frame_dropped", ("nested", "neg")]:
        root, nxt = data[key][..., 1:, :], data["next", key][..., :-1, :]
        assert torch.equal(torch.where(done, root, nxt), root)
    # reset frames: step index 0, delivered
    started = torch.cat([torch.ones_like(done[..., :1, :]), done], -2)
    assert (data["observation"][started] == 0).all()
    assert (data["drop_span"][started] == 0).all()
    assert not data["frame_dropped"][started].any()


# -- exact semantics on the counting env ---------------------------------------------------
def test_exact_held_values_and_spans_explicit_stream():
    env = counting(drop_rate=0.4, seed=3, stream_ids=[7])
    data = rollout(env, 60)
    expected = reference_drops(3, 7, range(60), 0.4)
    assert data["next", "frame_dropped"].squeeze(-1).tolist() == expected
    last, spans, seen = 0, [], []
    for t, d in enumerate(expected, start=1):
        last = last if d else t
        seen.append(float(last))
        spans.append(t - last)
    assert data["next", "observation"].squeeze(-1).tolist() == seen
    assert data["next", "drop_span"].squeeze(-1).tolist() == spans
    assert data["drop_span"][0].item() == 0 and data["observation"][0].item() == 0
    check_hold_semantics(data)
    # explicit stream ids: the pattern is a pure function of (seed, stream id, step)
    assert torch.equal(rollout(env, 60)["next", "frame_dropped"], data["next", "frame_dropped"])


def test_default_streams_differ_across_episodes():
    env = counting(drop_rate=0.5, seed=11)
    first, second = rollout(env, 40), rollout(env, 40)
    assert first["next", "frame_dropped"].squeeze(-1).tolist() == reference_drops(11, 0, range(40), 0.5)
    base = 1 << 32  # second episode of sub-env 0
    assert second["next", "frame_dropped"].squeeze(-1).tolist() == reference_drops(
        11, 0, range(base, base + 40), 0.5
    )
    assert not torch.equal(first["next", "frame_dropped"], second["next", "frame_dropped"])


def test_rate_zero_is_a_noop_apart_from_added_keys():
    base = rollout(CountingEnv([4, 6], [2]), 15)
    data = rollout(counting([4, 6], [2], drop_rate=0.0, seed=0), 15)
    for key in ["observation", ("nested", "neg"), "done", ("next", "observation"), ("next", "reward"), ("next", "done")]:
        assert torch.equal(data[key], base[key])
    assert (data["next", "drop_span"] == 0).all() and not data["next", "frame_dropped"].any()
    assert data["next", "drop_span"].dtype == torch.int64 and data["next", "frame_dropped"].dtype == torch.bool


def test_rate_one_delivers_only_reset_frames():
    data = rollout(counting([4, 6], [2], drop_rate=1.0, seed=0), 14)
    check_hold_semantics(data)
    assert (data["next", "observation"] == 0).all()
    assert data["next", "drop_span"][0].squeeze(-1).tolist() == [1, 2, 3, 4] * 3 + [1, 2]
    assert data["next", "drop_span"][1].squeeze(-1).tolist() == [1, 2, 3, 4, 5, 6] * 2 + [1, 2]


def test_max_drop_span_clamps_reported_span_only():
    data = rollout(counting(drop_rate=1.0, max_drop_span=3, seed=0), 6)
    assert data["next", "drop_span"].squeeze(-1).tolist() == [1, 2, 3, 3, 3, 3]
    assert (data["next", "observation"] == 0).all()  # the hold itself is not clamped
    assert data["next", "frame_dropped"].all()
    env = counting(drop_rate=1.0, max_drop_span=3, seed=0)
    assert env.observation_spec["drop_span"].space.high.item() == 3
    # the same on the tensor path (batches of more than 8 sub-envs)
    data = rollout(counting(100, [12], drop_rate=1.0, max_drop_span=3, seed=0), 6)
    assert (data["next", "drop_span"].squeeze(-1) == torch.tensor([1, 2, 3, 3, 3, 3])).all()


def test_partial_resets_exact():
    lengths = [3, 5, 7]
    env = counting(lengths, [3], drop_rate=0.5, seed=1)
    data = rollout(env, 30)
    check_hold_semantics(data)
    dropped = as_time_major(data, ("next", "frame_dropped"))
    for i, length in enumerate(lengths):
        assert dropped[i] == reference_episodes(1, i, length, 30, 0.5)


def test_per_sub_env_rates():
    env = counting(1000, [3], drop_rate=[0.0, 1.0, 0.5], seed=0)
    data = rollout(env, 50)
    dropped = data["next", "frame_dropped"].squeeze(-1)
    assert not dropped[0].any() and dropped[1].all() and 0 < dropped[2].sum() < 50
    env = counting(1000, [2], process=[MarkovDrop(0.0, 0.0), BernoulliDrop(1.0)], seed=0)
    dropped = rollout(env, 10)["next", "frame_dropped"].squeeze(-1)
    assert not dropped[0].any() and dropped[1].all()


def test_markov_bursts():
    proc = MarkovDrop(0.2, 0.9)
    env = counting(10_000, [64], process=proc, seed=5, in_keys=["observation"])
    dropped = rollout(env, 400)["next", "frame_dropped"].squeeze(-1)
    check_rate = dropped.float().mean().item()
    assert abs(check_rate - proc.drop_rate) < 0.04
    bursts = []
    for row in dropped.tolist():
        run = 0
        for d in row:
            if d:
                run += 1
            elif run:
                bursts.append(run)
                run = 0
    assert abs(sum(bursts) / len(bursts) - proc.mean_burst_length) < 1.0  # ~3 sigma with ~800 bursts


def test_empirical_bernoulli_rate():
    env = counting(10_000, [32], drop_rate=0.3, seed=2, in_keys=["observation"])
    dropped = rollout(env, 300)["next", "frame_dropped"]
    assert abs(dropped.float().mean().item() - 0.3) < 0.02  # 9600 draws, sd 0.0047


# -- RNG design ------------------------------------------------------------------------------
def test_global_rng_untouched():
    # draws never touch the global RNG; seed=None takes one value from it, at construction
    for seed in (None, 4):
        before = torch.random.get_rng_state()
        env = counting([5, 8], [2], drop_rate=0.5, seed=seed)
        if seed is None:  # exactly one int64 draw
            after = torch.random.get_rng_state()
            torch.random.set_rng_state(before)
            assert env.transform.seed == int(torch.empty((), dtype=torch.int64).random_().item())
            assert torch.equal(after, torch.random.get_rng_state())
        else:
            assert torch.equal(before, torch.random.get_rng_state())
        state = torch.random.get_rng_state()
        rollout(env, 20)
        env.set_seed(3)
        rollout(env, 20)
        assert torch.equal(state, torch.random.get_rng_state())


def test_stream_ids_make_episodes_independent_of_batching():
    ids = list(range(100, 112))
    big = rollout(counting(1000, [12], drop_rate=0.5, seed=9, stream_ids=ids), 40)  # tensor draws
    small = rollout(counting(1000, [3], drop_rate=0.5, seed=9, stream_ids=[105, 100, 111]), 40)
    big_d = as_time_major(big, ("next", "frame_dropped"))
    small_d = as_time_major(small, ("next", "frame_dropped"))
    assert small_d == [big_d[5], big_d[0], big_d[11]]
    for i in (0, 7):
        alone = rollout(counting(1000, drop_rate=0.5, seed=9, stream_ids=[ids[i]]), 40)
        assert as_time_major(alone, ("next", "frame_dropped"))[0] == big_d[i]
    assert big_d[0] != big_d[1]


def test_python_and_tensor_draws_agree():
    # batches of <= 8 draw in plain Python, larger ones with counter_uniform: same values
    for n in (1, 3, 9):
        t = FrameDropTransform(process=MarkovDrop(0.3, 0.8), seed=-123456789, stream_ids=list(range(50, 50 + n)))
        t._set_batch_shape(torch.Size([n]))
        tables = t._tables(torch.device("cpu"))
        counter = torch.arange(n, dtype=torch.int64).mul(977).add(3 << 32).unsqueeze(-1)
        span = torch.arange(n, dtype=torch.int64).remainder(3).unsqueeze(-1)  # previous frame dropped iff > 0
        py, py_span, *_ = t._draw_python(tables, counter, span)
        u = counter_uniform(t._seed_signed, tables["t_streams"], counter)
        expected = u < torch.where(span > 0, torch.tensor(0.8), torch.tensor(0.3))
        assert torch.equal(py, expected)
        assert torch.equal(py_span, torch.where(expected, span + 1, 0))


DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.mark.parametrize("device", DEVICES)
def test_device_draws_match_cpu(device):
    # on an accelerator every batch takes the tensor path; the pattern must match the CPU one
    for n in (1, 3, 12):
        data = {}
        for dev in ("cpu", device):
            env = TransformedEnv(
                CountingEnv([4, 6, 9] * 4 if n == 12 else [4, 6, 9][:n], [n], device=dev),
                FrameDropTransform(0.5, in_keys=HELD, seed=21),
            )
            data[dev] = rollout(env, 20).to("cpu")
        check_hold_semantics(data[device])
        for key in [("next", "frame_dropped"), ("next", "drop_span"), ("next", "observation")]:
            assert torch.equal(data["cpu"][key], data[device][key])


def test_set_seed_reseeds_drop_streams():
    env = counting([6, 9], [2], drop_rate=0.5, seed=0)
    env.set_seed(5)
    a = rollout(env, 30)
    env.set_seed(5)
    b = rollout(env, 30)
    env.set_seed(6)
    c = rollout(env, 30)
    assert torch.equal(a["next", "frame_dropped"], b["next", "frame_dropped"])
    assert not torch.equal(a["next", "frame_dropped"], c["next", "frame_dropped"])
    assert as_time_major(a, ("next", "frame_dropped"))[0][:6] == reference_drops(5, 0, range(6), 0.5)
    # a deep copy (as SerialEnv makes of duplicated envs) is seeded on its own
    twin = copy.deepcopy(env)
    twin.set_seed(42)
    assert twin.transform.seed == 42 and env.transform.seed == 6
    clone = pickle.loads(pickle.dumps(env))
    clone.set_seed(43)
    assert clone.transform.seed == 43 and env.transform.seed == 6


def make_worker(length, seed=None, rate=0.5):
    return TransformedEnv(CountingEnv(length), FrameDropTransform(rate, in_keys=HELD, seed=seed))


@pytest.mark.parametrize("batched_cls", [SerialEnv, ParallelEnv])
def test_batched_inside(batched_cls):
    # transform inside each worker: own copy, own seed from env.set_seed, partial resets
    kwargs = {"mp_start_method": "fork"} if batched_cls is ParallelEnv else {}
    env = batched_cls(2, [functools.partial(make_worker, 4), functools.partial(make_worker, 7)], **kwargs)
    try:
        check_env_specs(env)
        env.set_seed(0)
        a = rollout(env, 24)
        env.set_seed(0)
        b = rollout(env, 24)
        check_hold_semantics(a)
        assert torch.equal(a["next", "frame_dropped"], b["next", "frame_dropped"])
        d = as_time_major(a, ("next", "frame_dropped"))
        assert d[0][:4] != d[1][:4] or d[0][4:8] != d[1][4:8]  # different streams
        if batched_cls is SerialEnv:
            seeds = [w.transform.seed for w in env._envs]
            assert seeds[0] != seeds[1]
            for i, length in enumerate((4, 7)):
                assert d[i] == reference_episodes(seeds[i], 0, length, 24, 0.5)
    finally:
        env.close()


@pytest.mark.parametrize("batched_cls", [SerialEnv, ParallelEnv])
def test_batched_outside(batched_cls):
    kwargs = {"mp_start_method": "fork"} if batched_cls is ParallelEnv else {}
    base = batched_cls(2, [functools.partial(CountingEnv, 4), functools.partial(CountingEnv, 7)], **kwargs)
    env = TransformedEnv(base, FrameDropTransform(0.5, in_keys=HELD, seed=8))
    try:
        check_env_specs(env)
        data = rollout(env, 24)
        check_hold_semantics(data)
        d = as_time_major(data, ("next", "frame_dropped"))
        for i, length in enumerate((4, 7)):  # check_env_specs used episode 0
            assert d[i] == reference_episodes(8, i, length, 24, 0.5, first_episode=1)
    finally:
        env.close()


def test_check_env_specs_single_batched_compose():
    check_env_specs(counting(drop_rate=0.5, seed=0))
    check_env_specs(counting([3, 5, 7], [3], drop_rate=0.5, seed=0, max_drop_span=2))
    env = TransformedEnv(
        CountingEnv([3, 5], [2]),
        Compose(
            StepCounter(),
            TargetReturn(100.0, out_keys=["return_to_go"]),
            FrameDropTransform(0.5, in_keys=["observation", "return_to_go"], seed=0),
        ),
    )
    check_env_specs(env)
    assert "return_to_go" in env.full_state_spec.keys()
    assert env.full_observation_spec["drop_span"].dtype == torch.int64
    assert env.full_observation_spec["drop_span"].shape == (2, 1)
    assert env.full_observation_spec["frame_dropped"].dtype == torch.bool
    # the step inputs are private; the public entries are outputs only (later transforms may
    # rewrite or reshape them)
    for key in ["_frame_drop_counter", "_frame_drop_span", "_frame_drop_held_observation",
                "_frame_drop_held_return_to_go", "_frame_drop_true_return_to_go"]:
        assert key in env.full_state_spec.keys()
    for key in ["drop_span", "frame_dropped", "observation"]:
        assert key not in env.full_state_spec.keys()


# -- return-to-go ----------------------------------------------------------------------------
def rtg_env(base, target):
    return TransformedEnv(
        base,
        Compose(
            TargetReturn(target, out_keys=["return_to_go"], mode="reduce"),
            FrameDropTransform(0.6, in_keys=["observation", "return_to_go"], seed=4),
        ),
    )


def expected_rtg(target, reward, span, start):
    """target - cumulative true reward (float32, in the order TargetReturn subtracts), read at
    the last delivered frame; ``start`` marks the first step of each episode."""
    true, value = [], None
    for r, s in zip(reward.tolist(), start.tolist()):
        value = torch.tensor(target, dtype=torch.float32) if s else value
        value = value - torch.tensor(r, dtype=torch.float32)
        true.append(value)
    true = torch.stack(true)
    out = []
    for t, k in enumerate(span.tolist()):
        # k steps back (within the episode): the reset frame carries the target itself
        out.append(true[t - k] if k <= t and not start[t - k + 1 : t + 1].any() else torch.tensor(target))
    return torch.stack(out), true


def test_return_to_go_held_exactly_counting_env():
    env = rtg_env(CountingEnv([6, 9], [2]), 100.0)
    data = rollout(env, 30)
    for i in range(2):
        sub = data[i]
        done = sub["next", "done"].squeeze(-1)
        start = torch.cat([torch.tensor([True]), done[:-1]])
        exp, true = expected_rtg(100.0, sub["next", "reward"].squeeze(-1), sub["next", "drop_span"].squeeze(-1), start)
        assert torch.equal(sub["next", "return_to_go"].squeeze(-1), exp)
        assert torch.equal(sub["next", "_frame_drop_true_return_to_go"].squeeze(-1), true)
        # reset frames carry the target
        assert (sub["return_to_go"][start] == 100.0).all()
    # the true reward is untouched (the counting env's reward of step t is t)
    assert torch.equal(data["next", "reward"], data["next", "observation"] + data["next", "drop_span"])


def test_return_to_go_held_exactly_hopper():
    env = rtg_env(GymEnv("Hopper-v5"), 3600.0)
    env.set_seed(0)
    data = env.rollout(40, break_when_any_done=False)
    done = data["next", "done"].squeeze(-1)
    start = torch.cat([torch.tensor([True]), done[:-1]])
    span = data["next", "drop_span"].squeeze(-1)
    assert span.max() > 0
    exp, _ = expected_rtg(3600.0, data["next", "reward"].squeeze(-1), span, start)
    assert torch.equal(data["next", "return_to_go"].squeeze(-1), exp)


@pytest.mark.parametrize("rtg_key", ["return_to_go", ("nested", "rtg")])
def test_step_leaves_input_untouched(rtg_key):
    # the held/true swap before the inner step happens on a copy (nested entries included): the
    # caller's data keeps the held return-to-go the policy saw
    env = TransformedEnv(
        CountingEnv(50),
        Compose(
            TargetReturn(10.0, out_keys=[rtg_key]),
            FrameDropTransform(0.6, in_keys=["observation", rtg_key], seed=4),
        ),
    )
    td = zero_policy(env.reset())
    spans, rtgs = [], []
    for _ in range(12):
        snapshot = td.clone()
        out = env.step(td)
        assert (out.exclude("next") == snapshot).all()
        spans.append(out["next", "drop_span"].item())
        rtgs.append(out["next", rtg_key].item())
        td = zero_policy(step_mdp(out))
    assert max(spans) > 0
    # the counting env's reward of step t is t: the true return-to-go after step t is
    # 10 - t (t + 1) / 2, seen at the last delivered frame
    assert rtgs == [10.0 - (t - k) * (t - k + 1) / 2 for t, k in enumerate(spans, start=1)]


def test_seed_argument():
    assert FrameDropTransform(0.5, seed=torch.tensor(3)).seed == 3
    for bad in ("3", 1.5, True):
        with pytest.raises(TypeError, match="seed"):
            FrameDropTransform(0.5, seed=bad)


# -- real MuJoCo -----------------------------------------------------------------------------
def test_hopper_check_env_specs_and_rollout():
    env = TransformedEnv(GymEnv("Hopper-v5"), FrameDropTransform(0.5, seed=0, max_drop_span=20))
    check_env_specs(env)
    env.set_seed(1)
    data = env.rollout(50, break_when_any_done=False)
    obs, nxt = data["observation"], data["next", "observation"]
    dropped = data["next", "frame_dropped"].squeeze(-1)
    assert dropped.any() and (~dropped).any()
    assert torch.equal(nxt[dropped], obs[dropped])
    assert data["next", "drop_span"].shape == (50, 1)


# -- errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize("rate", [-0.1, 1.5, float("nan")])
def test_bad_rate(rate):
    with pytest.raises(ValueError, match="drop_rate"):
        FrameDropTransform(rate)


def test_bad_inputs():
    with pytest.raises(TypeError, match="drop_rate"):
        FrameDropTransform("high")
    with pytest.raises(ValueError, match=r"drop_rate\[1\]"):
        FrameDropTransform([0.1, 2.0])
    with pytest.raises(TypeError, match="process"):
        FrameDropTransform(process=0.5)
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="max_drop_span"):
            FrameDropTransform(0.5, max_drop_span=bad)
    with pytest.raises(ValueError, match="in_keys"):
        FrameDropTransform(0.5, in_keys=[])
    with pytest.raises(KeyError, match="'pixels'"):
        TransformedEnv(CountingEnv(5), FrameDropTransform(0.5, in_keys=["pixels"]))
    with pytest.raises(KeyError, match="return_to_go"):  # placed before TargetReturn
        TransformedEnv(
            CountingEnv(5),
            Compose(FrameDropTransform(0.5, in_keys=["return_to_go"]), TargetReturn(1.0, out_keys=["return_to_go"])),
        )
    with pytest.raises(ValueError, match=r"drop_rate has 2 entries.*batch_size \(3,\)"):
        TransformedEnv(CountingEnv(5, [3]), FrameDropTransform([0.1, 0.2]))
    with pytest.raises(ValueError, match="stream_ids has 2 entries"):
        TransformedEnv(CountingEnv(5, [3]), FrameDropTransform(0.1, stream_ids=[1, 2]))
    with pytest.raises(ValueError, match="stream_ids has 1 entries.*drop together"):
        TransformedEnv(CountingEnv(5, [3]), FrameDropTransform(0.1, stream_ids=[1]))
    with pytest.raises(TypeError, match="stream_ids"):
        FrameDropTransform(0.1, stream_ids=[1.5])
    env = counting(5, [3], seed=0)
    with pytest.raises(ValueError, match="stream_ids has 4 entries"):
        env.transform.stream_ids = [1, 2, 3, 4]
    with pytest.raises(NotImplementedError):
        FrameDropTransform(0.5)(env.reset())


def test_repr_and_public_export():
    import torchrl_defog

    assert torchrl_defog.FrameDropTransform is FrameDropTransform
    assert "MarkovDrop" in repr(FrameDropTransform(process=MarkovDrop(0.1, 0.5), seed=1))


def test_docstring_example():
    result = doctest.testmod(frame_drop_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


# -- property test ---------------------------------------------------------------------------
@settings(max_examples=15, deadline=None)
@given(
    p_kd=st.floats(0.0, 1.0),
    p_dd=st.floats(0.0, 1.0),
    seed=st.integers(-(2**62), 2**62),
    lengths=st.lists(st.integers(1, 9), min_size=1, max_size=4),
)
def test_property_matches_reference(p_kd, p_dd, seed, lengths):
    n = len(lengths)
    env = counting(lengths, [n], process=MarkovDrop(p_kd, p_dd), seed=seed)
    data = rollout(env, 12)
    check_hold_semantics(data)
    dropped = as_time_major(data, ("next", "frame_dropped"))
    for i, length in enumerate(lengths):
        assert dropped[i] == reference_episodes(seed, i, length, 12, p_kd, p_dd)


# -- state_dict, batched-worker seeding, reset keys -----------------------------------------
def test_state_dict_restores_streams_in_a_fresh_env():
    # stop a rollout half-way, restore into a fresh env: identical drops from there on, across
    # the next resets too (the episode count is part of the saved state)
    env = counting([4, 6], [2], drop_rate=0.5, seed=3)
    first = rollout(env, 9)
    state = env.state_dict()
    count = env.base_env.count.clone()
    td = step_mdp(first[..., -1])

    def resume(e):
        return e.rollout(15, zero_policy, tensordict=td.clone(), auto_reset=False, break_when_any_done=False)

    expected = resume(env)
    fresh = counting([4, 6], [2], drop_rate=0.5, seed=99)
    fresh.base_env.count.copy_(count)  # the mock env's own state
    assert not torch.equal(resume(fresh)["next", "frame_dropped"], expected["next", "frame_dropped"])
    fresh = counting([4, 6], [2], drop_rate=0.5, seed=99)
    fresh.base_env.count.copy_(count)
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    fresh.load_state_dict(torch.load(buf, weights_only=True))  # plain data: no code on load
    assert fresh.transform.seed == 3
    again = resume(fresh)
    assert expected["next", "done"].any()  # the continuation crosses episode boundaries
    for key in [("next", "frame_dropped"), ("next", "drop_span"), ("next", "observation")]:
        assert torch.equal(again[key], expected[key])


def test_state_dict_errors():
    t = FrameDropTransform(0.5, seed=1)
    with pytest.raises(ValueError, match="extra state"):
        t.set_extra_state({"seed": 1})
    env = counting([4, 6], [2], seed=0)
    rollout(env, 3)
    state = env.transform.get_extra_state()
    other = counting([4, 6, 8], [3], seed=0)
    with pytest.raises(ValueError, match=r"episode_index has shape \(2,\).*batch_size \(3,\)"):
        other.transform.set_extra_state(state)


def _same_seed_worker():
    return TransformedEnv(CountingEnv(50), FrameDropTransform(0.5, in_keys=HELD, seed=0))


def test_parallel_workers_with_one_seed_drop_in_lockstep_unless_seeded():
    # the pitfall documented under "Batched envs": copies built from the same arguments draw the
    # same stream; env.set_seed on the batched env gives each worker its own
    env = ParallelEnv(2, _same_seed_worker, mp_start_method="fork")
    try:
        d = as_time_major(rollout(env, 30), ("next", "frame_dropped"))
        assert d[0] == d[1]
        env.set_seed(0)
        d = as_time_major(rollout(env, 30), ("next", "frame_dropped"))
        assert d[0] != d[1]
    finally:
        env.close()


class _NestedDoneEnv(CountingEnv):
    """A counting env with a second, nested done signal (two reset keys)."""

    def __init__(self):
        super().__init__(10)
        scalar = (1,)
        flags = {k: Categorical(2, shape=scalar, dtype=torch.bool) for k in ("done", "terminated")}
        self.full_done_spec["agents"] = Composite(**flags, shape=())

    def _obs(self):
        out = super()._obs()
        out["agents"] = out.select("done", "terminated").clone()
        return out


def test_several_reset_keys_refused_at_attach():
    base_env = _NestedDoneEnv()
    assert len(base_env.reset_keys) == 2
    with pytest.raises(RuntimeError, match=r"single reset key.*'_reset'.*agents"):
        TransformedEnv(base_env, FrameDropTransform(0.5, seed=0))
    with pytest.raises(RuntimeError, match="single reset key"):
        TransformedEnv(base_env, Compose(StepCounter(), FrameDropTransform(0.5, seed=0)))
