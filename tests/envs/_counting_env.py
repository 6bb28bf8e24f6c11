"""A counting mock env for exact frame-drop tests.

``observation`` is the step index within the episode (0 at reset; float32 unless ``dtype``),
``("nested", "neg")`` its negative, and the reward of step ``t`` (the step that leads to observation ``t``) is ``t``. Each
sub-env ends its episodes after its own length, so batched rollouts see partial resets.
"""
from __future__ import annotations

from typing import Sequence, Union

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class CountingEnv(EnvBase):
    """Counting env with batch size ``batch_size`` and per-sub-env episode ``lengths``."""

    def __init__(self, lengths: Union[int, Sequence[int]] = 1000, batch_size=(), device="cpu", dtype=torch.float32):
        super().__init__(batch_size=torch.Size(batch_size), device=device)
        bs = self.batch_size
        self.lengths = torch.as_tensor(lengths, dtype=torch.int64, device=device).expand(bs).clone()
        self.count = torch.zeros(bs, dtype=torch.int64, device=device)
        self.dtype = dtype
        scalar = (*bs, 1)
        self.observation_spec = Composite(
            observation=Unbounded(shape=scalar, dtype=dtype),
            nested=Composite(neg=Unbounded(shape=scalar, dtype=torch.float32), shape=bs),
            shape=bs,
        )
        self.action_spec = Unbounded(shape=scalar, dtype=torch.float32)
        self.reward_spec = Unbounded(shape=scalar, dtype=torch.float32)
        self.full_done_spec = Composite(
            done=Categorical(2, shape=scalar, dtype=torch.bool),
            terminated=Categorical(2, shape=scalar, dtype=torch.bool),
            truncated=Categorical(2, shape=scalar, dtype=torch.bool),
            shape=bs,
        )

    def _obs(self) -> TensorDict:
        obs = self.count.to(self.dtype).unsqueeze(-1)
        done = (self.count >= self.lengths).unsqueeze(-1)
        return TensorDict(
            {
                "observation": obs,
                "nested": TensorDict({"neg": -obs.float()}, batch_size=self.batch_size),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None:
            self.count.zero_()
        else:
            self.count[reset.reshape(self.batch_size)] = 0
        return self._obs()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.count += 1
        out = self._obs()
        out.set("reward", self.count.to(torch.float32).unsqueeze(-1))
        return out

    def _set_seed(self, seed):
        return seed


def zero_policy(td: TensorDictBase) -> TensorDictBase:
    """Deterministic policy (``rollout`` without a policy would draw from the global RNG)."""
    return td.set("action", torch.zeros((*td.batch_size, 1), device=td.device))
