"""Misuse: wiring FrameDropTransform into a TorchRL env chain wrongly (TorchRL's own transform tests
put a transform in a single env, a batched env, a Compose, after other transforms, in a replay
buffer and through ``check_env_specs``; these are the ways that goes wrong with this one)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, SerialEnv, TargetReturn, TransformedEnv, UnsqueezeTransform, check_env_specs

from torchrl_defog import FrameDropTransform
from torchrl_defog.envs import FrameDelayTransform
from torchrl_defog.envs.frame_drop import FrameDropPlacementError

from ..envs._counting_env import CountingEnv


def test_second_frame_drop_transform_in_one_chain():
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(CountingEnv(), Compose(FrameDropTransform(0.8, seed=0), FrameDropTransform(0.5, seed=1)))
    assert str(err.value) == (
        "FrameDropTransform(process=BernoulliDrop(p=0.5), in_keys=['observation']) is placed after "
        "FrameDropTransform(process=BernoulliDrop(p=0.8), in_keys=['observation']) in the same env: two frame-drop "
        "processes share the held entries and the drop span, so the later one overwrites what the earlier one reports "
        "(the policy gets held frames with drop_span 0); drop frames with one transform and the composed process "
        "(here FrameDropTransform(0.9): rates 0.8 and 0.5 together): two independent Bernoulli rates p and q are one "
        "of rate 1 - (1 - p)(1 - q), delays with losses are FrameDelayTransform(max_delay, drop_rate=p), any other "
        "composition is a DropProcess given as FrameDropTransform(process=...)"
    )


def test_frame_delay_transform_beside_a_frame_drop_transform():
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(CountingEnv(), Compose(FrameDelayTransform(3, drop_rate=0.2), FrameDropTransform(0.5, seed=0)))
    msg = str(err.value)
    assert msg.startswith("FrameDropTransform(process=BernoulliDrop(p=0.5), in_keys=['observation']) is placed after "
                          "FrameDelayTransform(max_delay=3, drop_rate=0.2, in_keys=['observation']) in the same env")
    assert "\n" not in msg and "FrameDelayTransform(max_delay, drop_rate=p)" in msg


def test_frame_drop_transform_outside_a_batched_env_whose_workers_drop_already():
    batched = SerialEnv(2, lambda: TransformedEnv(CountingEnv(), FrameDropTransform(0.8, seed=0)))
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(batched, FrameDropTransform(0.5, seed=1))
    assert str(err.value).startswith(
        "FrameDropTransform(process=BernoulliDrop(p=0.5), in_keys=['observation']) is placed on an env that already "
        "outputs 'drop_span' (a frame-drop process below it, e.g. inside the sub-envs of a batched env)")


def test_frame_drop_transform_after_the_transform_that_stacks_the_context():
    with pytest.raises(FrameDropPlacementError) as err:
        TransformedEnv(CountingEnv(), Compose(
            UnsqueezeTransform(-2, in_keys=["observation"], out_keys=["observation_cat"]), FrameDropTransform(0.5, seed=0)))
    assert str(err.value) == (
        "FrameDropTransform(in_keys=['observation']) is placed after UnsqueezeTransform(in_keys=['observation'] -> "
        "out_keys=['observation_cat']), which derives 'observation_cat' from 'observation': those entries are built "
        "from true frames, so a policy reading them never sees a drop; place FrameDropTransform before "
        "UnsqueezeTransform (in a TorchRL Decision Transformer pipeline: right after TargetReturn, before "
        "UnsqueezeTransform and CatFrames)")


def test_return_to_go_held_before_target_return_makes_it():
    with pytest.raises(KeyError) as err:
        TransformedEnv(CountingEnv(), Compose(FrameDropTransform(0.5, in_keys=["observation", "return_to_go"], seed=0),
                                              TargetReturn(10.0, out_keys=["return_to_go"], mode="reduce")))
    assert err.value.args[0] == (
        "FrameDropTransform: in_key 'return_to_go' is not in the observation spec of the env it is attached to; "
        "available keys: ['observation', ('nested', 'neg')]. To hold 'return_to_go', place the transform after "
        "TargetReturn(..., out_keys=['return_to_go']).")


def test_holding_an_entry_the_env_does_not_observe():
    with pytest.raises(KeyError) as err:
        TransformedEnv(CountingEnv(), FrameDropTransform(0.5, in_keys=["pixels"], seed=0))
    assert err.value.args[0] == (
        "FrameDropTransform: in_key 'pixels' is not in the observation spec of the env it is attached to; "
        "available keys: ['observation', ('nested', 'neg')].")


def test_one_rate_per_sub_env_with_the_wrong_count():
    with pytest.raises(ValueError) as err:
        TransformedEnv(CountingEnv(batch_size=(3,)), FrameDropTransform([0.1, 0.2], seed=0))
    assert str(err.value) == ("drop_rate has 2 entries but the env has batch_size (3,) (3 sub-envs): give one value "
                              "or one per sub-env")


def test_frame_drop_transform_as_a_replay_buffer_transform():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), transform=FrameDropTransform(0.5, seed=0), batch_size=2)
    rb.extend(TensorDict({"observation": torch.zeros(4, 1)}, [4]))
    with pytest.raises(NotImplementedError) as err:
        rb.sample()
    assert str(err.value) == (
        "FrameDropTransform is an env transform (frames are dropped as the env steps); to drop frames in offline data "
        "use torchrl_defog.data.FrameDropSampler / torchrl_defog.drop.")


def test_env_set_seed_reaches_the_drop_streams():
    """Documented: TorchRL's TransformedEnv.set_seed seeds only the base env; the transform hooks it,
    so set_seed fixes the drops (and copies seeded alike drop alike, seeded apart drop apart)."""
    def drops(seed):
        env = TransformedEnv(CountingEnv(), FrameDropTransform(0.5, seed=123))
        env.set_seed(seed)
        return env.rollout(40)["next", "frame_dropped"].reshape(-1).tolist()

    assert drops(1) == drops(1) and drops(1) != drops(2)


def test_check_env_specs_passes_with_the_transform():
    """Documented: the held values, drop span and counter are registered in the specs (as
    TargetReturn registers its own), so TorchRL's check_env_specs passes, batched too."""
    check_env_specs(TransformedEnv(CountingEnv(), FrameDropTransform(0.5, seed=0)))
    check_env_specs(TransformedEnv(SerialEnv(2, CountingEnv), FrameDropTransform(0.5, seed=0)))
