"""Misuse: handing the drop-rate sweep an env that is already wired for frame dropping, or one that
is not float32."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.libs.gym import GymWrapper

from torchrl_defog import FrameDropTransform
from torchrl_defog.envs.frame_drop import FrameDropPlacementError
from torchrl_defog.envs.vector import ShardedVectorEnv
from torchrl_defog.eval import evaluate_drop_rates

REFUSAL = (
    "evaluate_drop_rates: the env built by env_factory already drops frames (FrameDropTransform(process="
    "BernoulliDrop(p=0.8), in_keys=['observation'])); the sweep applies each test drop process itself "
    "(drop_rates=[...]), so that env would drop frames twice and report a test rate that is not the one applied: "
    "give an env_factory without a frame-drop transform")


class _Linear:
    """A float32 policy (a float64 observation would fail in its matmul)."""

    def __init__(self):
        self.lin = torch.nn.Linear(11, 3)
        self.dtypes = set()

    def __call__(self, td):
        self.dtypes.update({td["observation"].dtype, td["return_to_go"].dtype})
        td["action"] = self.lin(td["observation"]).tanh().detach()
        return td


def _hopper(seeds):
    return GymWrapper(ShardedVectorEnv("Hopper-v5", seeds, workers=1))  # float64 observations


@pytest.mark.parametrize("rate", [0.0, 0.5])
def test_sweep_over_an_env_that_already_drops_frames(rate):
    with pytest.raises(FrameDropPlacementError) as err:
        evaluate_drop_rates(_Linear(), "hopper", drop_rates=[rate], episodes=1, max_steps=10, progress=False,
                            env_factory=lambda seeds: TransformedEnv(_hopper(seeds), FrameDropTransform(0.8, seed=1)))
    assert str(err.value) == REFUSAL


def test_sweep_over_a_float64_env_casts_it():
    """Documented: the sweep's pipeline starts with TorchRL's DoubleToFloat, so a float64 env
    (gymnasium MuJoCo through GymWrapper) reaches the policy as float32, and the process the sweep
    reports is the one its env applied."""
    policy = _Linear()
    sweep = evaluate_drop_rates(policy, "hopper", drop_rates=[0.5], episodes=1, max_steps=10, progress=False,
                                env_factory=_hopper)
    assert policy.dtypes == {torch.float32}
    assert sweep.drop_processes == {"0.5": {"type": "bernoulli", "p": 0.5}}
