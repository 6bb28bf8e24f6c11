"""One frame-drop process per env: a second FrameDropTransform (or a FrameDelayTransform beside one)
is refused in one line naming both and the composed process, wherever the chain puts it; the
placement roles are a registry a new transform class joins."""
from __future__ import annotations

import pytest
from torchrl.envs import Compose, DoubleToFloat, SerialEnv, Transform, TransformedEnv

from torchrl_defog import FrameDropTransform, MarkovDrop
from torchrl_defog.envs import FrameDelayTransform
from torchrl_defog.envs._frame_drop_placement import _ROLES, placement_role, register_placement_role
from torchrl_defog.envs.frame_drop import FrameDropPlacementError

from ._counting_env import CountingEnv

def test_second_frame_drop_in_a_compose_is_refused_naming_both():
    # the exact line (two Bernoulli rates and their composed rate) is in tests/misuse; a Markov
    # process has no closed-form composition: the message names the way, not a rate
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(CountingEnv(), Compose(FrameDropTransform(process=MarkovDrop(0.2, 0.7), seed=0), DoubleToFloat(),
                                              FrameDropTransform(0.5, seed=1)))
    msg = str(err.value)
    assert msg.startswith("FrameDropTransform(process=BernoulliDrop(p=0.5), in_keys=['observation']) is placed after "
                          "FrameDropTransform(process=MarkovDrop(p_keep_to_drop=0.2, p_drop_to_drop=0.7), "
                          "in_keys=['observation']) in the same env")
    assert "\n" not in msg and "(here" not in msg
    assert msg.endswith("drop frames with one transform and the composed process: two independent Bernoulli rates p "
                        "and q are one of rate 1 - (1 - p)(1 - q), delays with losses are FrameDelayTransform(max_delay, "
                        "drop_rate=p), any other composition is a DropProcess given as FrameDropTransform(process=...)")


def test_second_frame_drop_appended_or_on_a_nested_env_is_refused():
    env = TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0))
    with pytest.raises(FrameDropPlacementError, match="^FrameDropTransform.* is placed after FrameDropTransform"):
        env.append_transform(FrameDropTransform(0.5, seed=1))
    inner = TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0), auto_unwrap=False)
    with pytest.raises(FrameDropPlacementError, match=r"rates 0\.8 and 0\.5 together"):
        TransformedEnv(inner, FrameDropTransform(0.5, seed=1), auto_unwrap=False)


def test_second_frame_drop_inserted_before_is_refused_at_the_first_reset():
    env = TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0))
    env.insert_transform(0, FrameDropTransform(0.5, seed=1))
    with pytest.raises(FrameDropPlacementError, match=r"^FrameDropTransform\(process=BernoulliDrop\(p=0\.8\)"):
        env.reset()


def test_frame_delay_beside_frame_drop_is_refused_both_ways():
    delay = "FrameDelayTransform(max_delay=2, drop_rate=0, in_keys=['observation'])"
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(CountingEnv(), Compose(FrameDropTransform(0.8, seed=0), FrameDelayTransform(2)))
    assert str(err.value).startswith(f"{delay} is placed after FrameDropTransform(process=BernoulliDrop(p=0.8)")
    assert "FrameDelayTransform(max_delay, drop_rate=p)" in str(err.value)
    with pytest.raises(FrameDropPlacementError, match=r"^FrameDropTransform\(.*\) is placed after FrameDelayTransform"):
        TransformedEnv(CountingEnv(), Compose(FrameDelayTransform(2), FrameDropTransform(0.8, seed=0)))


def test_a_process_inside_batched_sub_envs_is_seen_through_the_specs():
    batched = SerialEnv(2, lambda: TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0)))
    with pytest.raises(FrameDropPlacementError, match=(
            r"^FrameDropTransform\(process=BernoulliDrop\(p=0\.5\), in_keys=\['observation'\]\) is placed on an env "
            r"that already outputs 'drop_span' \(a frame-drop process below it")):
        TransformedEnv(batched, FrameDropTransform(0.5, seed=1))


def test_one_process_per_env_is_still_fine():
    env = TransformedEnv(CountingEnv(), Compose(DoubleToFloat(), FrameDropTransform(0.8, seed=0)))
    data = env.rollout(5)
    assert data["next", "drop_span"].shape == (5, 1)
    assert placement_role(env.transform[-1]) == "drop_process"
    assert placement_role(env.transform[0]) is None


class _NeedsDrops(Transform):
    """A stand-in for a transform that works on delivered frames (e.g. one that fills dropped ones)."""

    def __init__(self):
        super().__init__(in_keys=["observation"], out_keys=["observation"])

    def set_container(self, container):
        super().set_container(container)
        from torchrl_defog.envs._frame_drop_placement import check_placement

        check_placement(self)


@pytest.fixture
def needs_drops():
    register_placement_role(_NeedsDrops, "after_drop_process", describe=lambda t: "_NeedsDrops()")
    yield _NeedsDrops
    _ROLES.pop(_NeedsDrops)


def test_a_registered_after_drop_transform_must_follow_the_process(needs_drops):
    TransformedEnv(CountingEnv(), Compose(FrameDropTransform(0.8, seed=0), needs_drops()))  # fine
    expected = ("_NeedsDrops() is placed before FrameDropTransform(process=BernoulliDrop(p=0.8), "
                "in_keys=['observation']): _NeedsDrops works on the frames the drop process delivers, so place it "
                "after FrameDropTransform")
    with pytest.raises(FrameDropPlacementError) as err:  # refused by the process, attached second
        TransformedEnv(CountingEnv(), Compose(needs_drops(), FrameDropTransform(0.8, seed=0)))
    assert str(err.value) == expected
    env = TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0))
    with pytest.raises(FrameDropPlacementError) as err:  # refused by itself, inserted first
        env.insert_transform(0, needs_drops())
    assert str(err.value) == expected


def test_a_required_after_drop_transform_without_a_process_is_refused():
    register_placement_role(_NeedsDrops, "after_drop_process", describe=lambda t: "_NeedsDrops()", required=True)
    try:
        with pytest.raises(FrameDropPlacementError, match=r"^_NeedsDrops\(\) works on dropped frames but no frame-drop "
                                                          r"process runs before it in this env"):
            TransformedEnv(CountingEnv(), _NeedsDrops())
        TransformedEnv(CountingEnv(), Compose(FrameDelayTransform(2), _NeedsDrops()))  # any process will do
    finally:
        _ROLES.pop(_NeedsDrops)


@pytest.mark.parametrize("kw,match", [
    (dict(role="before_drop"), r"role must be one of \('drop_process', 'after_drop_process'\), got 'before_drop'"),
    (dict(role="drop_process", required=True), "required=True applies to the 'after_drop_process' role only"),
])
def test_register_placement_role_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        register_placement_role(_NeedsDrops, **kw)
