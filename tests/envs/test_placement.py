"""Where FrameDropTransform goes in TorchRL's Decision Transformer env pipeline, and the refusal elsewhere.

The pipeline is the one of TorchRL's ``sota-implementations/decision_transformer/utils.py``
(``make_transformed_env``) on a real gymnasium ``Hopper-v5``: ``RewardScaling``, ``TargetReturn``
(reduce), ``TensorDictPrimer`` (the action), ``DoubleToFloat``, ``ObservationNorm``,
``UnsqueezeTransform`` (to ``*_cat``), ``CatFrames`` (the context window). The frame-drop transform
is put at every insertion point. Where it runs before ``UnsqueezeTransform`` the run is exact:
every held frame is the frame of the same pipeline without drops at the last delivered step, and
the last slot of the ``observation_cat`` window is the held observation. After
``UnsqueezeTransform`` the windows would be built from true frames (the policy would never see a
drop): refused with one line naming the transform, at attach time or at the first reset.
"""
from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import (
    CatFrames,
    Compose,
    DoubleToFloat,
    GymEnv,
    InitTracker,
    ObservationNorm,
    RenameTransform,
    RewardScaling,
    SerialEnv,
    StepCounter,
    TargetReturn,
    TensorDictPrimer,
    TransformedEnv,
    UnsqueezeTransform,
    check_env_specs,
)

from torchrl_defog import FrameDropTransform
from torchrl_defog.envs import FrameDelayTransform
from torchrl_defog.envs.frame_drop import FrameDropPlacementError

from ._counting_env import CountingEnv, zero_policy

ENV, CONTEXT, STEPS, RATE = "Hopper-v5", 3, 8, 0.5
CAT_IN = ["observation", "action", "return_to_go"]
CAT_OUT = ["observation_cat", "action_cat", "return_to_go_cat"]
NAMES = ["RewardScaling", "TargetReturn", "TensorDictPrimer", "DoubleToFloat", "ObservationNorm",
         "UnsqueezeTransform", "CatFrames"]
POSITIONS = range(len(NAMES) + 1)  # 0: on the base env, i: right after NAMES[i - 1]
UNSQUEEZE = NAMES.index("UnsqueezeTransform")
TARGET_RETURN = NAMES.index("TargetReturn")
KEY_SETS = {"obs": ["observation"], "obs+rtg": ["observation", "return_to_go"]}


def dt_transforms(base):
    """The transforms of TorchRL's DT ``make_transformed_env`` (eval variant, tiny context)."""
    return [
        RewardScaling(loc=0, scale=0.001, in_keys=["reward"], standard_normal=False),
        TargetReturn(3.6, out_keys=["return_to_go"], mode="reduce"),
        TensorDictPrimer(base.full_action_spec),
        DoubleToFloat(),
        ObservationNorm(loc=torch.full((11,), 0.1), scale=torch.full((11,), 2.0), in_keys="observation",
                        standard_normal=True),
        UnsqueezeTransform(-2, in_keys=CAT_IN, out_keys=CAT_OUT),
        CatFrames(in_keys=CAT_OUT, N=CONTEXT, dim=-2, padding="constant"),
    ]


def base_env(kind):
    if kind == "single":
        return GymEnv(ENV)
    return SerialEnv(2, functools.partial(GymEnv, ENV))


def dt_env(kind, position=None, keys=("observation",), build="append"):
    """The DT pipeline on ``kind``'s base env, a FrameDropTransform at ``position`` (None: none)."""
    base = base_env(kind)
    transforms = dt_transforms(base)
    if position is not None:
        transforms.insert(position, FrameDropTransform(RATE, in_keys=list(keys), seed=0))
    if build == "append":  # as dt.py builds it
        env = TransformedEnv(base)
        for t in transforms:
            env.append_transform(t)
        return env
    return TransformedEnv(base, Compose(*transforms))


class FixedActions:
    """Actions that do not depend on the observation (so that runs with and without drops step
    the same trajectory), small enough that Hopper stays healthy for STEPS steps."""

    def __init__(self, batch_size):
        gen = torch.Generator().manual_seed(7)
        self.actions = 0.3 * (2 * torch.rand(STEPS + 1, *batch_size, 3, generator=gen) - 1)
        self.t = 0

    def __call__(self, td):
        td.set("action", self.actions[self.t].clone())
        self.t += 1
        return td


def run(env):
    env.set_seed(0)  # seeds Hopper and the drop streams alike
    data = env.rollout(STEPS, FixedActions(env.batch_size), break_when_any_done=False)
    assert not data["next", "done"].any()  # one episode: step indices are frame indices
    return data


def frames(data, key):
    """``[*batch, STEPS + 1, ...]``: the frames 0..STEPS of ``key``."""
    t = data.ndim - 1
    return torch.cat([data[key].narrow(t, 0, 1), data["next", key]], dim=t)


def check_exact(data, ref, keys):
    span = data["next", "drop_span"].squeeze(-1)
    dropped = data["next", "frame_dropped"].squeeze(-1)
    assert bool(dropped.any()) and bool((~dropped).any())
    assert torch.equal(dropped, span > 0)
    prev = data["drop_span"].squeeze(-1)  # the span before each step
    assert bool((prev[..., 0] == 0).all())  # the reset frame is delivered
    assert torch.equal(prev[..., 1:], span[..., :-1])
    # drop_span: steps since the last delivered frame
    assert torch.equal(span, torch.where(dropped, prev + 1, torch.zeros_like(span)))
    assert torch.equal(data["next", "reward"], ref["next", "reward"])  # true rewards
    # the frame seen after step t is the frame t + 1 - span of the run without drops
    shown = torch.arange(1, STEPS + 1).expand_as(span) - span
    for key in ("observation", "return_to_go"):
        expected = frames(ref, key)
        if key in keys:
            index = shown.reshape(*shown.shape, *([1] * (expected.ndim - shown.ndim)))
            expected = expected.gather(shown.ndim - 1, index.expand(*shown.shape, *expected.shape[shown.ndim:]))
        else:
            expected = expected.narrow(shown.ndim - 1, 1, STEPS)
        assert torch.equal(data["next", key], expected), key
    # the windows the model reads are built from the held frames
    for root in (data, data["next"]):
        assert torch.equal(root["observation_cat"][..., -1, :], root["observation"])
        assert torch.equal(root["return_to_go_cat"][..., -1, :], root["return_to_go"])
    # older slots: the previous steps' views (the window shifts by one each step)
    assert torch.equal(data["next", "observation_cat"][..., :-1, :], data["observation_cat"][..., 1:, :])


def expected_outcome(position, keys):
    if "return_to_go" in keys and position <= TARGET_RETURN:
        return KeyError, r"in_key 'return_to_go' is not in the observation spec.*after TargetReturn"
    if position > UNSQUEEZE:
        names = ", ".join(f"{o!r} from {i!r}" for i, o in zip(CAT_IN, CAT_OUT) if i in keys)
        msg = (
            f"FrameDropTransform(in_keys={keys}) is placed after UnsqueezeTransform(in_keys={CAT_IN} -> "
            f"out_keys={CAT_OUT}), which derives {names}: those entries are built from true frames, "
            f"so a policy reading them never sees a drop; place FrameDropTransform before "
            f"UnsqueezeTransform (in a TorchRL Decision Transformer pipeline: right after TargetReturn, "
            f"before UnsqueezeTransform and CatFrames)"
        )
        return FrameDropPlacementError, msg
    return None, None


@pytest.fixture(scope="module")
def references():
    out = {}
    for kind in ("single", "serial"):
        env = dt_env(kind)
        out[kind] = run(env)
        env.close()
    return out


@pytest.mark.parametrize("kind", ["single", "serial"])
@pytest.mark.parametrize("keys", list(KEY_SETS), ids=list(KEY_SETS))
@pytest.mark.parametrize("position", POSITIONS, ids=[f"after-{n}" for n in ["base", *NAMES]])
def test_every_insertion_point(references, kind, keys, position):
    keys = KEY_SETS[keys]
    error, msg = expected_outcome(position, keys)
    if error is not None:
        for build in ("append", "compose"):
            with pytest.raises(error) as info:
                dt_env(kind, position, keys, build=build)
            text = str(info.value) if error is not KeyError else info.value.args[0]
            assert "\n" not in text
            if error is FrameDropPlacementError:
                assert isinstance(info.value, ValueError) and text == msg
        return
    env = dt_env(kind, position, keys)
    try:
        data = run(env)
        check_exact(data, references[kind], keys)
        # the drops do not depend on where the transform sits
        direct = TransformedEnv(base_env(kind), FrameDropTransform(RATE, seed=0))
        try:
            spans = run(direct)["next", "drop_span"]
        finally:
            direct.close()
        assert torch.equal(data["next", "drop_span"], spans)
    finally:
        env.close()


@pytest.mark.parametrize("kind", ["single", "serial"])
@pytest.mark.parametrize("position", [TARGET_RETURN + 1, UNSQUEEZE], ids=["after-TargetReturn", "before-Unsqueeze"])
def test_check_env_specs_valid_placements(kind, position):
    env = dt_env(kind, position, KEY_SETS["obs+rtg"])
    try:
        check_env_specs(env, seed=0)
    finally:
        env.close()


def _worker(position):
    base = GymEnv(ENV)
    return TransformedEnv(base, Compose(*_with_drop(dt_transforms(base), position)))


def _with_drop(transforms, position):
    transforms.insert(position, FrameDropTransform(RATE, in_keys=["observation", "return_to_go"], seed=0))
    return transforms


def test_inside_batched_workers():
    # the pipeline inside the workers of a batched env: exact where valid, refused in the main
    # process at construction elsewhere
    env = SerialEnv(2, functools.partial(_worker, TARGET_RETURN + 1))
    try:
        check_env_specs(env, seed=0)
        env.set_seed(0)
        data = env.rollout(STEPS, FixedActions(env.batch_size), break_when_any_done=False)
        assert torch.equal(data["next", "observation_cat"][..., -1, :], data["next", "observation"])
        d = data["next", "frame_dropped"].squeeze(-1)
        assert bool(d.any()) and torch.equal(data["next", "observation"][d], data["observation"][d])
    finally:
        env.close()
    for position in (UNSQUEEZE + 1, UNSQUEEZE + 2):
        with pytest.raises(FrameDropPlacementError, match="placed after UnsqueezeTransform"):
            SerialEnv(2, functools.partial(_worker, position)).reset()


# -- the hook: attach time, else first use -----------------------------------------------------
def unsqueeze_obs():
    return UnsqueezeTransform(-2, in_keys=["observation"], out_keys=["observation_cat"])


def test_refused_when_inserted_before_later():
    # a valid env; a derived copy inserted before the transform afterwards: refused at the next reset
    env = TransformedEnv(CountingEnv(5), Compose(DoubleToFloat(), FrameDropTransform(RATE, seed=0)))
    env.rollout(3, zero_policy)
    env.insert_transform(0, unsqueeze_obs())
    with pytest.raises(FrameDropPlacementError, match=r"after UnsqueezeTransform.*place FrameDropTransform before"):
        env.reset()


def test_refused_env_stays_refused():
    # a refused append leaves the transform in the chain: the env refuses to run, never silently drops
    env = TransformedEnv(CountingEnv(5), unsqueeze_obs())
    fd = FrameDropTransform(RATE, seed=0)
    with pytest.raises(FrameDropPlacementError):
        env.append_transform(fd)
    with pytest.raises(FrameDropPlacementError):
        env.rollout(3, zero_policy)


def test_refused_in_a_compose_before_attach():
    # the earlier siblings are known: refused when the Compose is built
    with pytest.raises(FrameDropPlacementError, match="after UnsqueezeTransform"):
        Compose(unsqueeze_obs(), FrameDropTransform(RATE, seed=0))
    # keys not known yet (TargetReturn reads its in_keys from its parent): judged once attached
    compose = Compose(TargetReturn(10.0, out_keys=["return_to_go"]),
                      FrameDropTransform(RATE, in_keys=["observation", "return_to_go"], seed=0))
    check_env_specs(TransformedEnv(CountingEnv(5), compose))


def test_refused_below_a_nested_transformed_env():
    inner = TransformedEnv(CountingEnv(5), unsqueeze_obs())
    with pytest.raises(FrameDropPlacementError, match="after UnsqueezeTransform"):
        TransformedEnv(inner, FrameDropTransform(RATE, seed=0), auto_unwrap=False)


@pytest.mark.parametrize(
    "earlier",
    [
        lambda: [ObservationNorm(loc=1.0, scale=2.0, in_keys=["observation"])],  # in place
        lambda: [CatFrames(3, dim=-1, in_keys=["observation"])],  # in place
        lambda: [RenameTransform(["observation"], ["true_observation"], create_copy=True)],  # a plain copy
        lambda: [StepCounter(), InitTracker(), TargetReturn(9.0)],  # other keys
    ],
    ids=["ObservationNorm", "CatFrames-in-place", "RenameTransform-copy", "StepCounter-InitTracker-TargetReturn"],
)
def test_allowed_before(earlier):
    env = TransformedEnv(CountingEnv(5), Compose(*earlier(), FrameDropTransform(RATE, seed=0)))
    check_env_specs(env, seed=0)


def test_derived_copy_held_too_is_allowed():
    # the derived window is held with the observation: consistent at the last delivered frame
    env = TransformedEnv(CountingEnv(9), Compose(
        unsqueeze_obs(), CatFrames(3, dim=-2, in_keys=["observation_cat"]),
        FrameDropTransform(RATE, in_keys=["observation", "observation_cat"], seed=0)))
    check_env_specs(env, seed=0)
    data = env.rollout(8, zero_policy)
    assert torch.equal(data["next", "observation_cat"][..., -1, :], data["next", "observation"])


def test_frame_delay_transform_placement():
    with pytest.raises(FrameDropPlacementError, match=r"^FrameDelayTransform\(in_keys=\['observation'\]\) is placed after Unsq"):
        TransformedEnv(CountingEnv(9), Compose(unsqueeze_obs(), FrameDelayTransform(2, seed=0)))
    env = TransformedEnv(CountingEnv(9), Compose(FrameDelayTransform(2, seed=0), unsqueeze_obs()))
    data = env.rollout(8, zero_policy)
    assert torch.equal(data["next", "observation_cat"][..., -1, :], data["next", "observation"])
    env.insert_transform(0, unsqueeze_obs())  # now before it: refused at the next reset
    with pytest.raises(FrameDropPlacementError, match="FrameDelayTransform"):
        env.reset()
