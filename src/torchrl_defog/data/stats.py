"""Dataset statistics computed once and stored with a checkpoint."""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Optional, Sequence

import torch
from tensordict import TensorDict

__all__ = ["DatasetStats"]

_TENSOR_FIELDS = ("obs_mean", "obs_std", "action_low", "action_high")
#: Optional fields: ``to_dict`` leaves them out while they are ``None`` (so the stats of a run that
#: records none are the same dict as before they existed), ``from_dict`` defaults them to ``None``.
_OPTIONAL_FIELDS = ("ref_min_score", "ref_max_score")


@dataclass
class DatasetStats:
    """Observation, action and return statistics of an offline dataset.

    The observation mean/std are taken over the dataset's real transitions (the ``"observation"``
    rows of the flat TED TensorDict; padding added later by samplers never enters). ``obs_std`` is
    floored at ``eps`` so constant features do not divide by zero. Return statistics are over the
    undiscounted episode returns. ``ref_min_score`` / ``ref_max_score`` are the dataset's reference
    returns for normalised scores when a run records them (``None``: not recorded; ``defog eval``
    prefers them to the dataset's metadata and to the env's built-in ones). ``to_dict`` /
    ``state_dict`` give plain Python values that fit in a ``torch.save`` checkpoint or JSON (the
    reference returns only when set); ``from_dict`` / ``load_state_dict`` invert them and read
    dicts written before the reference returns existed.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({
        ...     "observation": torch.tensor([[0.0], [2.0], [4.0]]),
        ...     "action": torch.tensor([[-1.0], [0.5], [1.0]]),
        ...     "episode": torch.tensor([0, 0, 1]),
        ...     ("next", "reward"): torch.tensor([[1.0], [2.0], [5.0]]),
        ... }, batch_size=[3])
        >>> stats = DatasetStats.from_dataset(td)
        >>> stats.obs_mean, stats.return_mean, stats.num_episodes
        (tensor([2.]), 4.0, 2)
        >>> DatasetStats.from_dict(stats.to_dict()) == stats
        True
    """

    obs_mean: torch.Tensor
    obs_std: torch.Tensor
    action_low: torch.Tensor
    action_high: torch.Tensor
    obs_dim: int
    act_dim: int
    num_transitions: int
    num_episodes: int
    max_episode_length: int
    return_mean: float
    return_std: float
    return_min: float
    return_max: float
    eps: float = 1e-6
    ref_min_score: Optional[float] = None
    ref_max_score: Optional[float] = None

    @classmethod
    def from_dataset(
        cls,
        td: TensorDict,
        *,
        action_low: Sequence[float] | torch.Tensor | None = None,
        action_high: Sequence[float] | torch.Tensor | None = None,
        info=None,
        eps: float = 1e-6,
    ) -> "DatasetStats":
        """Compute the statistics of a flat TED TensorDict (see ``data.minari.load_dataset``).

        Action bounds come from ``action_low`` / ``action_high``, else from ``info`` (a
        ``DatasetInfo``: the action space's box), else from the data's per-dimension min / max.
        """
        for key in ("observation", "action", "episode", ("next", "reward")):
            if key not in td.keys(include_nested=True):
                raise KeyError(f"DatasetStats.from_dataset: key {key!r} missing from the dataset")
        if td.ndim != 1 or td.numel() == 0:
            raise ValueError(
                f"DatasetStats.from_dataset: expected a non-empty flat [N] TensorDict, got "
                f"batch_size {tuple(td.batch_size)}"
            )
        obs = td["observation"].to(torch.float64).reshape(td.numel(), -1)
        act = td["action"].to(torch.float64).reshape(td.numel(), -1)
        if not torch.isfinite(obs).all():
            raise ValueError("DatasetStats.from_dataset: non-finite values in 'observation'")
        mean = obs.mean(0)
        std = obs.std(0, unbiased=False).clamp_min(eps)
        if action_low is None and info is not None and info.action_low is not None:
            action_low, action_high = info.action_low, info.action_high
        low = act.min(0).values if action_low is None else torch.as_tensor(action_low)
        high = act.max(0).values if action_high is None else torch.as_tensor(action_high)
        episode = td["episode"].reshape(-1)
        _, inverse, counts = torch.unique(episode, return_inverse=True, return_counts=True)
        rew = td["next", "reward"].to(torch.float64).reshape(-1)
        returns = torch.zeros(len(counts), dtype=torch.float64).index_add_(0, inverse, rew)
        return cls(
            obs_mean=mean.float(),
            obs_std=std.float(),
            action_low=low.reshape(-1).float(),
            action_high=high.reshape(-1).float(),
            obs_dim=obs.shape[-1],
            act_dim=act.shape[-1],
            num_transitions=td.numel(),
            num_episodes=len(counts),
            max_episode_length=int(counts.max()),
            return_mean=float(returns.mean()),
            return_std=float(returns.std(unbiased=False)),
            return_min=float(returns.min()),
            return_max=float(returns.max()),
            eps=eps,
        )

    def normalize_observation(self, obs: torch.Tensor) -> torch.Tensor:
        """``(obs - obs_mean) / obs_std``."""
        return (obs - self.obs_mean.to(obs)) / self.obs_std.to(obs)

    def observation_norm(self, in_keys=("observation",), out_keys=None):
        """A TorchRL ``ObservationNorm`` applying the same normalisation on the env side."""
        from torchrl.envs.transforms import ObservationNorm

        return ObservationNorm(
            loc=self.obs_mean.clone(), scale=self.obs_std.clone(), in_keys=list(in_keys),
            out_keys=None if out_keys is None else list(out_keys), standard_normal=True,
        )

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None and f.name in _OPTIONAL_FIELDS:
                continue
            out[f.name] = v.tolist() if isinstance(v, torch.Tensor) else v
        return out

    state_dict = to_dict

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DatasetStats":
        names = {f.name for f in fields(cls)}
        missing = names - set(d) - {"eps", *_OPTIONAL_FIELDS}
        if missing:
            raise KeyError(f"DatasetStats.from_dict: missing keys {sorted(missing)}")
        kw = {k: d[k] for k in names if k in d}
        for k in _TENSOR_FIELDS:
            kw[k] = torch.as_tensor(kw[k], dtype=torch.float32)
        return cls(**kw)

    load_state_dict = from_dict

    def __eq__(self, other) -> bool:
        if not isinstance(other, DatasetStats):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, torch.Tensor):
                if not torch.equal(a, b):
                    return False
            elif a != b:
                return False
        return True
