"""FrameDropTransform(seed=None) follows torch's seed; an explicit seed keeps its own streams."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import SerialEnv, TransformedEnv

from torchrl_defog import FrameDropTransform

from ._counting_env import CountingEnv, zero_policy


def spans(env, steps):
    return env.rollout(steps, zero_policy, break_when_any_done=False)["next", "drop_span"].squeeze(-1).tolist()


def built_after(torch_seed, lengths=10, batch_size=()):
    torch.manual_seed(torch_seed)
    return TransformedEnv(CountingEnv(lengths, batch_size), FrameDropTransform(0.5))


@pytest.mark.parametrize("lengths,batch_size", [(10, ()), ([4, 7], (2,))], ids=["single", "batched"])
def test_torch_manual_seed_fixes_the_drops(lengths, batch_size):
    a, b = built_after(3, lengths, batch_size), built_after(3, lengths, batch_size)
    assert a.transform.seed == b.transform.seed
    assert spans(a, 40) == spans(b, 40)
    c = built_after(4, lengths, batch_size)
    assert c.transform.seed != a.transform.seed
    assert spans(c, 40) != spans(built_after(3, lengths, batch_size), 40)


def test_seed_none_is_drawn_at_construction_only():
    torch.manual_seed(0)
    expected = int(torch.empty((), dtype=torch.int64).random_().item())
    env = built_after(0)
    assert env.transform.seed == expected
    torch.manual_seed(123)  # the torch RNG after construction does not matter
    first = spans(env, 30)
    torch.manual_seed(0)
    assert spans(built_after(0), 30) == first


def test_serial_workers_built_after_one_seed():
    # SerialEnv builds its workers one after the other: each draws its own seed, the same ones
    # after the same torch.manual_seed
    def make():
        return TransformedEnv(CountingEnv(9), FrameDropTransform(0.5))

    runs = []
    for _ in range(2):
        torch.manual_seed(5)
        env = SerialEnv(2, make)
        drops = spans(env, 20)
        runs.append(([w.transform.seed for w in env._envs], drops))
        env.close()
    assert runs[0] == runs[1]
    assert runs[0][0][0] != runs[0][0][1]


# values recorded from the code before seed=None followed torch (explicit seeds are unchanged)
RECORDED = [
    (dict(seed=123), 10, (), 24,
     [0, 1, 0, 0, 0, 1, 0, 0, 1, 2, 1, 0, 0, 1, 2, 3, 4, 5, 6, 0, 1, 0, 0, 0]),
    (dict(drop_rate=0.3, seed=2**40 + 7), [4, 7], (2,), 16,
     [[1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 1, 1, 2]]),
    (dict(seed=-5, stream_ids=[11, 3]), [5, 6], (2,), 12,
     [[1, 0, 1, 2, 3, 1, 0, 1, 2, 3, 1, 0], [0, 1, 2, 0, 0, 1, 0, 1, 2, 0, 0, 1]]),
]


@pytest.mark.parametrize("kwargs,lengths,batch_size,steps,expected", RECORDED)
def test_explicit_seed_unchanged(kwargs, lengths, batch_size, steps, expected):
    kwargs = {"drop_rate": 0.5, **kwargs}
    rate = kwargs.pop("drop_rate")
    for torch_seed in (0, 1):  # whatever torch's seed
        torch.manual_seed(torch_seed)
        env = TransformedEnv(CountingEnv(lengths, batch_size), FrameDropTransform(rate, **kwargs))
        assert spans(env, steps) == expected
