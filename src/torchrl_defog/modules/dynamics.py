"""DynamicsModel: a one-step model of the env learned from the offline data, to predict lost frames.

Between two delivered frames, the state of a MuJoCo body is, to a good approximation, a function
of the last delivered frame and the actions the agent itself sent since; the offline dataset
holds the transitions to learn it from. :class:`DynamicsModel` predicts the next observation
from ``(observation, action)`` (an MLP on normalised inputs that predicts the normalised change
of state, optionally an ensemble whose spread is an output, optionally the reward too);
:meth:`DynamicsModel.rollout` rolls it open loop through a sequence of actions. The env side
(:class:`~torchrl_defog.envs.PredictedFrameTransform`), the train-time fill
(``make_defog_buffer(..., placeholder="predicted")``) and the controller use it to give the policy
a predicted frame where the link lost one.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Optional, Union

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from ..errors import CheckpointError
from ..io import load_checkpoint, require_keys, save_checkpoint

__all__ = ["DynamicsModel", "DYNAMICS_KIND"]

#: The ``"kind"`` entry of a dynamics checkpoint (a policy checkpoint has none).
DYNAMICS_KIND = "torchrl_defog.dynamics"


class _EnsembleLinear(nn.Module):
    """``E`` independent linear layers applied to ``[E, B, fan_in]`` at once (one batched matmul)."""

    def __init__(self, members: int, fan_in: int, fan_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, fan_in, fan_out))
        self.bias = nn.Parameter(torch.empty(members, 1, fan_out))
        bound = 1.0 / math.sqrt(fan_in)  # nn.Linear's default initialisation, per member
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class DynamicsModel(TensorDictModuleBase):
    """A learned one-step dynamics model: ``(observation, action) -> next observation``.

    The network is an MLP (``depth`` hidden layers of ``hidden`` units, SiLU) on the normalised
    observation and the action; it outputs the normalised change of state
    ``(next_obs - obs - delta_loc) / delta_scale`` (and, with ``predict_reward=True``, the
    normalised reward). ``ensemble_size > 1`` trains that many networks at once (batched
    matmuls): the prediction is their mean and ``spread_key`` holds their standard deviation per
    feature, a measure of how far the model is from its data. The normalisation is set from the
    data with :meth:`set_normalisation` and saved with the weights.

    As a TorchRL module it reads ``in_keys = [observation_key, action_key]`` and writes
    ``next_observation_key`` (default ``("next", "observation")``) and ``spread_key``
    (``"dynamics_spread"``), plus ``reward_key`` (``("next", "reward")``) with a reward head.
    The tensor-level calls are :meth:`predict` (one step) and :meth:`rollout` (open loop through
    a sequence of actions).

    Args:
        observation_dim (int): size of the flat observation.
        action_dim (int): size of the action.

    Keyword Args:
        hidden (int): units per hidden layer. Defaults to 256.
        depth (int): hidden layers. Defaults to 3.
        ensemble_size (int): networks in the ensemble. Defaults to 1.
        predict_reward (bool): add a reward output. Defaults to False.
        observation_key, action_key, next_observation_key, spread_key, reward_key (NestedKey):
            the entries read and written by :meth:`forward`.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.modules import DynamicsModel
        >>> model = DynamicsModel(11, 3, hidden=32, depth=2, ensemble_size=3)
        >>> td = model(TensorDict({"observation": torch.randn(5, 11), "action": torch.rand(5, 3)}, [5]))
        >>> td["next", "observation"].shape, td["dynamics_spread"].shape
        (torch.Size([5, 11]), torch.Size([5, 11]))
        >>> # open loop: the frame 4 steps after the first, through the 4 actions sent since
        >>> model.rollout(torch.randn(5, 11), torch.rand(5, 4, 3)).shape
        torch.Size([5, 4, 11])
    """

    def __init__(
        self,
        observation_dim: int,
        action_dim: int,
        *,
        hidden: int = 256,
        depth: int = 3,
        ensemble_size: int = 1,
        predict_reward: bool = False,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
        spread_key: NestedKey = "dynamics_spread",
        reward_key: NestedKey = ("next", "reward"),
    ):
        super().__init__()
        for name, value, low in (("observation_dim", observation_dim, 1), ("action_dim", action_dim, 1),
                                 ("hidden", hidden, 1), ("depth", depth, 1), ("ensemble_size", ensemble_size, 1)):
            if isinstance(value, bool) or int(value) != value or value < low:
                raise ValueError(f"DynamicsModel: {name} must be an integer >= {low}, got {value!r}")
        self.observation_dim, self.action_dim = int(observation_dim), int(action_dim)
        self.hidden, self.depth, self.ensemble_size = int(hidden), int(depth), int(ensemble_size)
        self.predict_reward = bool(predict_reward)
        self.observation_key, self.action_key = unravel_key(observation_key), unravel_key(action_key)
        self.next_observation_key = unravel_key(next_observation_key)
        self.spread_key, self.reward_key = unravel_key(spread_key), unravel_key(reward_key)
        self.in_keys = [self.observation_key, self.action_key]
        self.out_keys = [self.next_observation_key, self.spread_key] + ([self.reward_key] if predict_reward else [])
        sizes = [self.observation_dim + self.action_dim] + [self.hidden] * self.depth
        out_dim = self.observation_dim + (1 if self.predict_reward else 0)
        self.layers = nn.ModuleList(_EnsembleLinear(self.ensemble_size, a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.head = _EnsembleLinear(self.ensemble_size, sizes[-1], out_dim)
        d = self.observation_dim
        self.register_buffer("obs_loc", torch.zeros(d))
        self.register_buffer("obs_scale", torch.ones(d))
        self.register_buffer("delta_loc", torch.zeros(d))
        self.register_buffer("delta_scale", torch.ones(d))
        self.register_buffer("reward_loc", torch.zeros(1))
        self.register_buffer("reward_scale", torch.ones(1))

    # -- normalisation ---------------------------------------------------------------------
    @torch.no_grad()
    def set_normalisation(self, observation: torch.Tensor, next_observation: torch.Tensor,
                          reward: Optional[torch.Tensor] = None, *, eps: float = 1e-6) -> None:
        """Set the input and target normalisation from transitions (``[N, D]`` tensors)."""
        obs = observation.reshape(-1, self.observation_dim).double()
        delta = next_observation.reshape(-1, self.observation_dim).double() - obs
        self.obs_loc.copy_(obs.mean(0))
        self.obs_scale.copy_(obs.std(0).clamp_min(eps))
        self.delta_loc.copy_(delta.mean(0))
        self.delta_scale.copy_(delta.std(0).clamp_min(eps))
        if reward is not None:
            r = reward.reshape(-1).double()
            self.reward_loc.fill_(float(r.mean()))
            self.reward_scale.fill_(max(float(r.std()), eps))

    # -- the network -------------------------------------------------------------------------
    def members(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Every member's normalised output, ``[E, *batch, D (+1 with a reward head)]``."""
        batch = observation.shape[:-1]
        x = torch.cat([(observation - self.obs_loc) / self.obs_scale, action.to(observation.dtype)], -1)
        x = x.reshape(1, -1, x.shape[-1]).expand(self.ensemble_size, -1, -1)
        for layer in self.layers:
            x = nn.functional.silu(layer(x))
        out = self.head(x)
        return out.reshape(self.ensemble_size, *batch, out.shape[-1])

    def predict(self, observation: torch.Tensor, action: torch.Tensor):
        """``(next observation, spread, reward or None)`` of one step; ``[*batch, D]`` each
        (the reward ``[*batch, 1]``), in the observation's dtype (a float64 env's frames are
        computed in the model's float32). With one member the spread is zeros."""
        self._check_shapes(observation, action)
        dtype = observation.dtype  # computed in the model's dtype, returned in the input's
        observation = observation.to(self.obs_loc.dtype)
        out = self.members(observation, action)
        d = self.observation_dim
        nxt = observation + out[..., :d] * self.delta_scale + self.delta_loc  # [E, *batch, D]
        mean = nxt.mean(0)
        spread = nxt.std(0, correction=0) if self.ensemble_size > 1 else torch.zeros_like(mean)
        reward = None
        if self.predict_reward:
            reward = (out[..., d:].mean(0) * self.reward_scale + self.reward_loc).to(dtype)
        return mean.to(dtype), spread.to(dtype), reward

    def rollout(self, observation: torch.Tensor, actions: torch.Tensor, *, return_rewards: bool = False):
        """Open loop: the frames after each of ``actions`` (``[*batch, k, A]``) from ``observation``
        (``[*batch, D]``): ``[*batch, k, D]`` (and the predicted rewards ``[*batch, k, 1]`` with
        ``return_rewards=True``, which needs a reward head)."""
        if return_rewards and not self.predict_reward:
            raise ValueError("DynamicsModel.rollout(return_rewards=True) needs a model built with predict_reward=True")
        frames, rewards, obs = [], [], observation
        for j in range(actions.shape[-2]):
            obs, _, reward = self.predict(obs, actions[..., j, :])
            frames.append(obs)
            rewards.append(reward)
        if not frames:
            empty = observation.new_zeros(*observation.shape[:-1], 0, self.observation_dim)
            return (empty, observation.new_zeros(*observation.shape[:-1], 0, 1)) if return_rewards else empty
        out = torch.stack(frames, -2)
        return (out, torch.stack(rewards, -2)) if return_rewards else out

    def _check_shapes(self, observation: torch.Tensor, action: torch.Tensor) -> None:
        if observation.shape[-1:] != (self.observation_dim,) or action.shape[-1:] != (self.action_dim,) \
                or observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"DynamicsModel: expected observation [..., {self.observation_dim}] and action "
                f"[..., {self.action_dim}] with the same batch, got {tuple(observation.shape)} and "
                f"{tuple(action.shape)}"
            )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, action = tensordict.get(self.observation_key), tensordict.get(self.action_key)
        nxt, spread, reward = self.predict(obs, action)
        tensordict.set(self.next_observation_key, nxt)
        tensordict.set(self.spread_key, spread)
        if reward is not None:
            tensordict.set(self.reward_key, reward)
        return tensordict

    # -- files ---------------------------------------------------------------------------------
    def config(self) -> dict:
        """The constructor arguments (plain data), as a checkpoint stores them."""
        return {"observation_dim": self.observation_dim, "action_dim": self.action_dim, "hidden": self.hidden,
                "depth": self.depth, "ensemble_size": self.ensemble_size, "predict_reward": self.predict_reward}

    def save(self, path: Union[str, Path], **extra) -> Path:
        """Write a weights-only checkpoint (the config, weights and normalisation, and ``extra``
        plain data such as the training report), atomically."""
        state = {k: v.detach().cpu() for k, v in self.state_dict().items()}
        return save_checkpoint(path, {"kind": DYNAMICS_KIND, "config": self.config(), "state_dict": state, **extra})

    @classmethod
    def from_checkpoint(cls, path: Union[str, Path], *, map_location="cpu", **keys) -> "DynamicsModel":
        """Rebuild a model saved by :meth:`save` (loaded with ``weights_only=True``); ``keys``
        are the entry names of :meth:`forward` (``observation_key=...``)."""
        payload = load_checkpoint(path)
        if payload.get("kind") != DYNAMICS_KIND:
            raise CheckpointError(path, f"is not a dynamics-model checkpoint (kind {payload.get('kind')!r}, "
                                        f"expected {DYNAMICS_KIND!r}); train one with `defog dynamics`")
        require_keys(payload, path, "config", "state_dict", what="dynamics checkpoint")
        model = cls(**payload["config"], **keys)
        model.load_state_dict(payload["state_dict"])
        return model.to(map_location).eval()

    def extra_repr(self) -> str:
        return (f"observation_dim={self.observation_dim}, action_dim={self.action_dim}, hidden={self.hidden}, "
                f"depth={self.depth}, ensemble_size={self.ensemble_size}, predict_reward={self.predict_reward}")

