"""The random-rate drop process in the Hydra ConfigStore: env side and sampler side."""
from __future__ import annotations

import torch
from hydra.utils import instantiate
from torchrl.envs import GymEnv, TransformedEnv

from torchrl_defog.drop import RandomRateDrop
from torchrl_defog.hydra.configs import FrameDropSamplerConfig, FrameDropTransformConfig, RandomRateDropConfig


def test_transform_and_sampler_from_configs():
    t = instantiate(FrameDropTransformConfig(process=RandomRateDropConfig(0.1, 0.9, window=50), seed=0))
    assert t.processes == [RandomRateDrop(0.1, 0.9, window=50)]
    env = TransformedEnv(GymEnv("Hopper-v5"), t)
    assert env.rollout(5, break_when_any_done=False)["next", "drop_span"].shape == (5, 1)
    s = instantiate(FrameDropSamplerConfig(context_len=4, process=RandomRateDropConfig(0.0, 1.0), seed=0))
    assert s._schedule(0) == RandomRateDrop(0.0, 1.0)  # the process of every mask draw
    start = torch.zeros(50, dtype=torch.bool)
    start[0] = True
    assert not bool(s._schedule(0).sample_mask(start, torch.Generator().manual_seed(0))[0])


def test_run_sections_take_the_range():
    from omegaconf import OmegaConf

    from torchrl_defog.hydra.schema import FIELD_PATHS

    assert FIELD_PATHS["drop_rate_range"] == "sampler.drop_rate_range"
    assert FIELD_PATHS["finetune_drop_rate_range"] == "finetune.drop_rate_range"
    assert OmegaConf.create({"r": [0.0, 1.0]}).r == [0.0, 1.0]
