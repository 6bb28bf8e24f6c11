"""A lossy Hopper-v5 from TorchRL's own env and transform configs with transform=frame_drop right
after TargetReturn, transforms on both sides; check_env_specs-clean; composed through the store."""
import pytest

pytest.importorskip("hydra")

import torch  # noqa: E402
from hydra import compose, initialize  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402
from torchrl.trainers.algorithms.configs import (  # noqa: E402
    ComposeConfig, DoubleToFloatConfig, GymEnvConfig, ObservationNormConfig, StepCounterConfig, TargetReturnConfig,
    TransformedEnvConfig,
)

import torchrl_defog.hydra  # noqa: E402,F401  (registers the configs)
from torchrl_defog.envs import FrameDropTransform  # noqa: E402
from torchrl_defog.hydra.configs import FrameDelayTransformConfig, FrameDropTransformConfig  # noqa: E402


def _hopper(*middle, after=()):
    return TransformedEnvConfig(base_env=GymEnvConfig(env_name="Hopper-v5"), transform=ComposeConfig(transforms=[
        DoubleToFloatConfig(), StepCounterConfig(max_steps=30),
        TargetReturnConfig(target_return=4000.0, out_keys=["return_to_go"]), *middle, *after]))


def test_lossy_hopper_from_torchrl_configs():
    drop = FrameDropTransformConfig(drop_rate=0.8, in_keys=["observation", "return_to_go"], seed=0)
    norm = ObservationNormConfig(loc=0.0, scale=2.0, in_keys=["observation"], out_keys=["observation_scaled"])
    env = instantiate(_hopper(drop, after=[norm]))
    t = env.transform
    assert [type(x).__name__ for x in t] == ["DoubleToFloat", "StepCounter", "TargetReturn", "FrameDropTransform",
                                             "ObservationNorm"]
    check_env_specs(env, seed=0)
    env.set_seed(0)
    td = env.rollout(12, break_when_any_done=False)
    spans = td["drop_span"].squeeze(-1)
    assert spans[0] == 0 and spans.max() > 0
    obs = td["observation"]
    dropped = spans[1:] > 0  # a dropped frame repeats the held one, the transform after it sees that
    assert torch.equal(obs[1:][dropped], obs[:-1][dropped])
    assert torch.equal(td["observation_scaled"], obs * 2.0)  # ObservationNorm: obs * scale + loc
    # the config builds what the class builds
    direct = FrameDropTransform(0.8, in_keys=["observation", "return_to_go"], seed=0)
    assert repr(t[3]) == repr(direct)


def test_composed_from_the_store_with_group_choices_and_overrides():
    ConfigStore.instance().store(name="lossy_hopper_test", node={
        "defaults": [{"transform@drop": "frame_drop"}, {"drop_process@drop.process": "markov"}, "_self_"],
        "drop": {"in_keys": ["observation", "return_to_go"], "seed": 3},
        "env": _hopper("${drop}"),
    })
    with initialize(version_base="1.3", config_path=None):
        cfg = compose("lossy_hopper_test", ["drop.process.p_drop_to_drop=0.5"])
    env = instantiate(cfg.env)
    drop = env.transform[3]
    assert type(drop).__name__ == "FrameDropTransform"
    assert (drop.processes[0].p_keep_to_drop, drop.processes[0].p_drop_to_drop) == (0.2, 0.5)
    check_env_specs(env, seed=0)
    late = instantiate(_hopper(FrameDelayTransformConfig(max_delay=2, in_keys=["observation", "return_to_go"])))
    assert type(late.transform[3]).__name__ == "FrameDelayTransform"
    check_env_specs(late, seed=0)
