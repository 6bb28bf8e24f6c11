"""FrameDropTransform composed with TorchRL transforms before and after it (TorchRL's own style).

Every case runs a chain ``before -> FrameDropTransform`` or ``FrameDropTransform -> after`` on the
counting env (``observation`` = step index within the episode), unbatched, batched with partial
resets, and inside the workers of a ``SerialEnv`` / ``ParallelEnv``, and checks against the same
chain *without* the frame-drop transform: a frame seen ``k`` steps after the last delivered one is
exactly what that chain shows at the last delivered frame, rewards and done flags are the true
ones, and ``check_env_specs`` passes.
"""
from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import (
    CatFrames,
    Compose,
    DoubleToFloat,
    ObservationNorm,
    ParallelEnv,
    RewardScaling,
    SerialEnv,
    TargetReturn,
    TransformedEnv,
    UnsqueezeTransform,
    check_env_specs,
)

from torchrl_defog import FrameDropTransform

from ._counting_env import CountingEnv, zero_policy

OTHERS = {
    "ObservationNorm": lambda: ObservationNorm(loc=1.0, scale=2.0, in_keys=["observation"]),
    "CatFrames": lambda: CatFrames(3, dim=-1, in_keys=["observation"]),
    "CatFramesNewKey": lambda: CatFrames(3, dim=-1, in_keys=["observation"], out_keys=["stacked"]),
    "UnsqueezeTransform": lambda: UnsqueezeTransform(-1, in_keys=["observation"]),
    "DoubleToFloat": lambda: DoubleToFloat(in_keys=["observation"]),
    "RewardScaling": lambda: RewardScaling(loc=0.5, scale=2.0),
    "TargetReturn": lambda: TargetReturn(100.0, out_keys=["return_to_go"]),
}
RATE, STEPS = 0.5, 24


def fd_in_keys(name, where):
    keys = ["observation", ("nested", "neg")]
    if name == "TargetReturn" and where == "before":
        keys.append("return_to_go")  # the paper's return-to-go hold
    return keys


def chain(name, where, with_drop=True, seed=0):
    other = OTHERS[name]()
    if not with_drop:
        return Compose(other)
    fd = FrameDropTransform(RATE, in_keys=fd_in_keys(name, where), seed=seed)
    return Compose(other, fd) if where == "before" else Compose(fd, other)


def base(length, batch_size=(), name=""):
    dtype = torch.float64 if name == "DoubleToFloat" else torch.float32
    return CountingEnv(length, batch_size, dtype=dtype)


def worker(length, name, where, with_drop):
    return TransformedEnv(base(length, name=name), chain(name, where, with_drop))


def make_env(kind, name, where, with_drop=True):
    if kind == "single":
        return TransformedEnv(base(5, name=name), chain(name, where, with_drop))
    if kind == "batched":  # one env of batch size 2, episodes of 3 and 5 steps: partial resets
        return TransformedEnv(base([3, 5], [2], name=name), chain(name, where, with_drop))
    fns = [functools.partial(worker, n, name, where, with_drop) for n in (3, 5)]
    if kind == "serial":
        return SerialEnv(2, fns)
    return ParallelEnv(2, fns, mp_start_method="fork")


def rollout(env):
    env.set_seed(0)
    data = env.rollout(STEPS, zero_policy, break_when_any_done=False)
    return data if data.ndim == 2 else data.unsqueeze(0)


def view_keys(name, where):
    keys = ["observation", ("nested", "neg")]
    if name == "CatFramesNewKey":
        keys.append("stacked")
    if name == "TargetReturn":
        keys.append("return_to_go")
    return keys


def step_indices(done):
    """Within-episode step index of the root and the next frame of every step ``[B, T]``."""
    s_root = torch.zeros_like(done, dtype=torch.int64)
    for t in range(1, done.shape[1]):
        s_root[:, t] = torch.where(done[:, t - 1], 0, s_root[:, t - 1] + 1)
    return s_root, s_root + 1


def by_step_index(ref, key):
    """{(sub-env, step index): view} of the chain without frame dropping."""
    done = ref["next", "done"].squeeze(-1)
    s_root, s_next = step_indices(done)
    table = {}
    for i in range(done.shape[0]):
        for t in range(done.shape[1]):
            table[(i, int(s_root[i, t]))] = ref[key][i, t]
            table[(i, int(s_next[i, t]))] = ref["next", key][i, t]
    return table


def check_against_reference(data, ref, name, where):
    assert torch.equal(data["next", "reward"], ref["next", "reward"])  # true rewards
    assert torch.equal(data["next", "done"], ref["next", "done"])
    done = data["next", "done"].squeeze(-1)
    s_root, s_next = step_indices(done)
    held = set(fd_in_keys(name, where))
    spans = {"root": data["drop_span"].squeeze(-1), "next": data["next", "drop_span"].squeeze(-1)}
    assert bool((spans["next"] > 0).any()) and bool((spans["next"] == 0).any())
    for key in view_keys(name, where):
        table = by_step_index(ref, key)
        # a key is held when the frame-drop transform holds it or it is computed from a held key
        # by a transform after it; TargetReturn after the transform computes from true rewards
        is_held = key in held or (key == "stacked" and where == "after")
        # after CatFrames (in place or to a new key) only the newest of the stacked frames is the
        # held one; the older slots are the views of the previous steps
        stacked = where == "after" and (
            (name == "CatFrames" and key == "observation") or (name == "CatFramesNewKey" and key == "stacked")
        )
        for side, s in (("root", s_root), ("next", s_next)):
            value = data[key] if side == "root" else data["next", key]
            for i in range(done.shape[0]):
                for t in range(done.shape[1]):
                    k = int(spans[side][i, t]) if is_held else 0
                    expected = table[(i, int(s[i, t]) - k)]
                    got = value[i, t]
                    if stacked:
                        got, expected = got[..., -1:], expected[..., -1:]
                    assert torch.equal(got, expected), (key, side, i, t, got, expected)
        if stacked:  # the older slots shift by one each step within an episode
            cat = data[key]
            nxt = data["next", key]
            assert torch.equal(nxt[..., :-1], cat[..., 1:])


CASES = [(name, where) for name in OTHERS for where in ("before", "after")]


@pytest.mark.parametrize("kind", ["single", "batched", "serial", "parallel"])
@pytest.mark.parametrize("name,where", CASES, ids=[f"{n}-{w}" for n, w in CASES])
def test_compose(kind, name, where):
    if (name, where) == ("CatFramesNewKey", "before"):
        # the stacked copy would be built from true frames: refused (tests/envs/test_placement.py)
        with pytest.raises(ValueError, match=r"placed after CatFrames\(in_keys=\['observation'\] -> out_keys=\['stacked'\]\)"):
            env = make_env(kind, name, where)
            try:
                env.reset()
            finally:
                env.close()
        return
    env = make_env(kind, name, where)
    ref_env = make_env(kind, name, where, with_drop=False)
    try:
        check_env_specs(env, seed=0)
        data, ref = rollout(env), rollout(ref_env)
        check_against_reference(data, ref, name, where)
    finally:
        env.close()
        ref_env.close()


def test_issue_example_observation_norm_after():
    # the report: ObservationNorm after the transform normalised held frames again
    env = TransformedEnv(
        base([3, 5], [2]),
        Compose(FrameDropTransform(0.5, seed=0), ObservationNorm(loc=1.0, scale=2.0, in_keys=["observation"])),
    )
    data = env.rollout(16, zero_policy, break_when_any_done=False)
    d = data["next", "frame_dropped"].squeeze(-1)
    assert d.sum() > 3
    assert torch.equal(data["next", "observation"][d], data["observation"][d])
    # every view is loc + scale * (a true step index): never normalised twice
    seen = (data["next", "observation"] - 1.0) / 2.0
    assert torch.equal(seen, seen.round()) and bool((seen >= 0).all())
