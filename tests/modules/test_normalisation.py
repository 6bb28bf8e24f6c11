"""Normalisation stated once: the actors' TorchRL pipeline mode and check_env_normalisation."""
import warnings

import pytest
import torch
from torchrl.envs import Compose, ObservationNorm, RewardScaling, TargetReturn, TransformedEnv
from torchrl.modules import DecisionTransformerInferenceWrapper

from torchrl_defog.modules import (
    DeFogActor,
    DeFogInferenceWrapper,
    OnlineDeFogActor,
    check_env_normalisation,
    make_defog_policy,
)

from ._tiny import inputs, tiny_config
from ._toy_env import ACT, OBS, ToyEnv


def _dt_pipeline_env(reward_scale=0.001, obs_norm=True):
    """TorchRL's dt script normalisation: RewardScaling before TargetReturn, an ObservationNorm."""
    transforms = [RewardScaling(loc=0.0, scale=reward_scale), TargetReturn(3.6, out_keys=["return_to_go"])]
    if obs_norm:
        transforms.append(ObservationNorm(loc=torch.full((OBS,), 0.5), scale=torch.full((OBS,), 2.0),
                                          in_keys=["observation"], standard_normal=True))
    return TransformedEnv(ToyEnv([5]), Compose(*transforms))


def _caught(env, policy):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        found = check_env_normalisation(env, policy)
    assert [str(w.message) for w in caught] == found
    assert all(w.category is UserWarning and "\n" not in str(w.message) for w in caught)
    return found


@pytest.mark.parametrize("cls", [DeFogActor, OnlineDeFogActor])
def test_pipeline_mode_is_the_default_model_on_normalised_inputs(cls):
    """normalize=False on env-normalised inputs == the default model on raw inputs."""
    loc, scale = torch.tensor([0.5, -1.0, 2.0]), torch.tensor([2.0, 0.5, 3.0])
    torch.manual_seed(0)
    inside = cls(OBS, ACT, tiny_config(), obs_loc=loc, obs_scale=scale).eval()  # rtg_scale=1000
    outside = cls(OBS, ACT, tiny_config(), normalize=False).eval()
    assert (inside.normalize, outside.normalize) == (True, False)
    assert float(outside.transformer.rtg_scale) == 1.0
    assert outside.transformer.obs_loc.eq(0).all() and outside.transformer.obs_scale.eq(1).all()
    outside.load_state_dict({k: v for k, v in inside.state_dict().items()
                             if k.split(".")[-1] not in ("obs_loc", "obs_scale", "rtg_scale")}, strict=False)
    x = inputs(4)
    x.pop("timestep")
    env_side = dict(x, observation=(x["observation"] - loc) / scale, return_to_go=x["return_to_go"] / 1000.0)
    torch.testing.assert_close(outside(**env_side), inside(**x), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match=r"normalize=False.*\['rtg_scale'\]"):
        cls(OBS, ACT, tiny_config(), normalize=False, rtg_scale=1000.0)


def test_check_warns_when_env_and_model_both_scale():
    env = _dt_pipeline_env()
    default = make_defog_policy(DeFogActor(OBS, ACT, tiny_config()))  # rtg_scale=1000, unit obs stats
    found = _caught(env, default)
    assert len(found) == 1 and found[0].startswith("the return-to-go is scaled twice")
    assert "RewardScaling(scale=0.001)" in found[0] and "rtg_scale=1000" in found[0] and "normalize=False" in found[0]
    # model observation statistics and an ObservationNorm: a second finding
    with_stats = DeFogActor(OBS, ACT, tiny_config(), obs_loc=torch.ones(OBS), obs_scale=torch.full((OBS,), 2.0))
    found = _caught(env, with_stats)
    assert [f.split(":")[0] for f in found] == ["the return-to-go is scaled twice", "the observations are normalised twice"]
    # wrappers (ours and TorchRL's) hold the model; nested TransformedEnv are read
    nested = TransformedEnv(env, TargetReturn(1.0, out_keys=["other"]), auto_unwrap=False)
    assert isinstance(nested.base_env, TransformedEnv)
    assert len(_caught(nested, DeFogInferenceWrapper(default, inference_context=4))) == 1
    assert len(_caught(env, DecisionTransformerInferenceWrapper(default))) == 1


def test_check_is_silent_when_normalisation_is_stated_once():
    pipeline = make_defog_policy(DeFogActor(OBS, ACT, tiny_config(), normalize=False))
    default = make_defog_policy(DeFogActor(OBS, ACT, tiny_config()))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert check_env_normalisation(_dt_pipeline_env(), pipeline) == []  # the TorchRL pipeline
        assert check_env_normalisation(_dt_pipeline_env(obs_norm=False), pipeline) == []
        raw = TransformedEnv(ToyEnv([5]), TargetReturn(3600.0, out_keys=["return_to_go"]))
        assert check_env_normalisation(raw, default) == []  # this package's pipeline
        assert check_env_normalisation(_dt_pipeline_env(reward_scale=1.0, obs_norm=False), default) == []
        assert check_env_normalisation(ToyEnv([5]), default) == []
    assert check_env_normalisation(_dt_pipeline_env(), default, warn=False)  # findings, no warning


def test_check_uninitialised_observation_norm_and_bad_policy():
    env = TransformedEnv(ToyEnv([5]), ObservationNorm(in_keys=["observation"]))  # stats to come
    stats = DeFogActor(OBS, ACT, tiny_config(), obs_loc=torch.ones(OBS))
    assert _caught(env, stats)[0].startswith("the observations are normalised twice")
    with pytest.raises(TypeError, match="DropSpanDecisionTransformer"):
        check_env_normalisation(env, torch.nn.Linear(2, 2))
