"""Trajectory structure of a flat offline dataset, and the per-step keys DeFog needs.

A flat TED dataset (a ``TensorDict`` of batch size ``[N]``) stores trajectories one after the
other. Everything that samples windows or draws drop masks needs the same few arrays, computed
once: where each trajectory starts, how long it is, and for every transition the index of its
trajectory's first step. :class:`TrajectoryIndex` holds them; :func:`add_trajectory_keys` adds
``"timestep"`` and ``"return_to_go"`` to data that lacks them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["DONE_KEYS", "TrajectoryIndex", "add_trajectory_keys", "check_flat_data"]

#: The end-of-trajectory flags of a TED dataset, OR-ed together when no trajectory id exists.
DONE_KEYS: tuple = (("next", "done"), ("next", "terminated"), ("next", "truncated"))


def check_flat_data(data, name: str = "data") -> int:
    """Check that ``data`` is a non-empty flat TensorDict ``[N]`` and return ``N``."""
    if not isinstance(data, TensorDictBase):
        raise TypeError(f"{name} must be a TensorDict of batch size [N], got {type(data).__name__}")
    if data.batch_dims != 1:
        raise ValueError(
            f"{name} must be a flat TensorDict of batch size [N] (trajectories stored one after "
            f"the other), got batch size {tuple(data.batch_size)}"
        )
    n = int(data.batch_size[0])
    if n == 0:
        raise ValueError(f"{name} is empty (batch size [0]): nothing to sample from")
    return n


def _flat_per_step(value: torch.Tensor, n: int, key) -> torch.Tensor:
    if value.shape[:1] != (n,) or value[0].numel() != 1:
        raise ValueError(
            f"{key!r} must hold one value per transition (shape [N] or [N, 1] with N={n}), "
            f"got shape {tuple(value.shape)}"
        )
    return value.reshape(n)


@dataclass
class TrajectoryIndex:
    """Trajectory boundaries of a flat dataset of ``N`` transitions in ``T`` trajectories.

    Attributes:
        traj_start: bool ``[N]``, True at the first transition of every trajectory.
        start_of: int64 ``[N]``, index of the first transition of each transition's trajectory.
        starts: int64 ``[T]``, first index of every trajectory.
        lengths: int64 ``[T]``, number of transitions of every trajectory.

    Examples:
        >>> import torch
        >>> from torchrl_defog.data import TrajectoryIndex
        >>> ti = TrajectoryIndex.from_starts(torch.tensor([True, False, False, True, False]))
        >>> ti.starts.tolist(), ti.lengths.tolist(), ti.start_of.tolist()
        ([0, 3], [3, 2], [0, 0, 0, 3, 3])
    """

    traj_start: torch.Tensor
    start_of: torch.Tensor
    starts: torch.Tensor
    lengths: torch.Tensor

    def to(self, device) -> "TrajectoryIndex":
        """The same index on ``device``."""
        return TrajectoryIndex(*(t.to(device) for t in (self.traj_start, self.start_of, self.starts, self.lengths)))

    @property
    def num_transitions(self) -> int:
        return int(self.traj_start.numel())

    @property
    def num_trajectories(self) -> int:
        return int(self.starts.numel())

    @property
    def max_length(self) -> int:
        return int(self.lengths.max())

    @property
    def end_of(self) -> torch.Tensor:
        """int64 ``[N]``: index of the last transition of each transition's trajectory."""
        traj_id = self.traj_start.long().cumsum(0) - 1
        return (self.starts + self.lengths - 1)[traj_id]

    def windows(self, context_len: int, batch_size: int, generator: Optional[torch.Generator] = None,
                device=None, length_weighted: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """``(index, mask)``, int64 and bool ``[batch_size, context_len]``: windows anchored at a
        drawn last step ``e``, covering ``[max(trajectory start, e - K + 1), e]`` and right-padded
        by repeating ``e`` (``mask`` False there). ``e`` is uniform over all transitions
        (``length_weighted``) or uniform within a uniformly drawn trajectory; drawn from
        ``generator`` on ``device``."""
        g, dev = generator, device
        if length_weighted:
            end = torch.randint(self.num_transitions, (batch_size,), generator=g, device=dev)
        else:
            which = torch.randint(self.num_trajectories, (batch_size,), generator=g, device=dev)
            length = self.lengths[which]
            offset = (torch.rand(batch_size, generator=g, device=dev) * length).long()
            end = self.starts[which] + torch.minimum(offset, length - 1)
        end = end.unsqueeze(1)
        first = torch.maximum(self.start_of[end], end - (context_len - 1))
        index = first + torch.arange(context_len, device=dev)
        mask = index <= end
        return torch.minimum(index, end), mask

    @classmethod
    def from_starts(cls, traj_start: torch.Tensor) -> "TrajectoryIndex":
        traj_start = torch.as_tensor(traj_start).reshape(-1).bool().clone()
        n = traj_start.numel()
        if n == 0:
            raise ValueError("cannot index the trajectories of an empty dataset")
        traj_start[0] = True
        idx = torch.arange(n, device=traj_start.device)
        start_of = torch.where(traj_start, idx, torch.zeros_like(idx)).cummax(0).values
        starts = idx[traj_start]
        ends = torch.cat([starts[1:], starts.new_tensor([n])])
        return cls(traj_start=traj_start, start_of=start_of, starts=starts, lengths=ends - starts)

    @classmethod
    def from_data(
        cls,
        data: TensorDictBase,
        traj_key: Optional[NestedKey] = "episode",
        end_keys: Sequence[NestedKey] = DONE_KEYS,
    ) -> "TrajectoryIndex":
        """Trajectory boundaries from a trajectory id (preferred) or from done flags.

        A new trajectory starts where ``data[traj_key]`` changes value; without that key, after
        every transition where one of ``end_keys`` is True. Raises ``KeyError`` naming the keys
        looked for when neither exists.
        """
        n = check_flat_data(data)
        ids = data.get(traj_key, None) if traj_key is not None else None
        if ids is not None:
            ids = _flat_per_step(ids, n, traj_key)
            start = torch.ones(n, dtype=torch.bool, device=ids.device)
            start[1:] = ids[1:] != ids[:-1]
            return cls.from_starts(start)
        flags = [data.get(key, None) for key in end_keys]
        flags = [_flat_per_step(f, n, k).bool() for f, k in zip(flags, end_keys) if f is not None]
        if not flags:
            raise KeyError(
                f"cannot find trajectory boundaries: the data has neither a trajectory id "
                f"{traj_key!r} nor any done flag among {list(end_keys)}; found keys "
                f"{sorted(map(str, data.keys(True, True)))}"
            )
        end = torch.stack(flags).any(0)
        start = torch.ones(n, dtype=torch.bool, device=end.device)
        start[1:] = end[:-1]
        return cls.from_starts(start)


def add_trajectory_keys(
    data: TensorDictBase,
    *,
    traj_key: Optional[NestedKey] = "episode",
    end_keys: Sequence[NestedKey] = DONE_KEYS,
    reward_key: NestedKey = ("next", "reward"),
    timestep_key: NestedKey = "timestep",
    return_to_go_key: NestedKey = "return_to_go",
    index: Optional[TrajectoryIndex] = None,
) -> TensorDictBase:
    """Return ``data`` (a shallow copy) with ``"timestep"`` and ``"return_to_go"`` where missing.

    ``timestep`` (int64 ``[N, 1]``) is the step's position in its trajectory; ``return_to_go``
    (float32 ``[N, 1]``) is the undiscounted sum of rewards from the step to the trajectory's
    end, including the step's own reward (accumulated in float64). Keys already present are
    left untouched.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_defog.data import add_trajectory_keys
        >>> td = TensorDict({"episode": torch.tensor([0, 0, 0, 1, 1]),
        ...                  ("next", "reward"): torch.tensor([[1.], [2.], [3.], [4.],
        ...                                                    [5.]])}, [5])
        >>> out = add_trajectory_keys(td)
        >>> out["timestep"].squeeze(-1).tolist(), out["return_to_go"].squeeze(-1).tolist()
        ([0, 1, 2, 0, 1], [6.0, 5.0, 3.0, 9.0, 5.0])
    """
    n = check_flat_data(data)
    need_t = data.get(timestep_key, None) is None
    need_r = data.get(return_to_go_key, None) is None
    if not (need_t or need_r):
        return data
    if index is None:
        index = TrajectoryIndex.from_data(data, traj_key, end_keys)
    data = data.copy()
    positions = torch.arange(n, device=index.start_of.device)
    if need_t:
        data.set(timestep_key, (positions - index.start_of).unsqueeze(-1))
    if need_r:
        reward = data.get(reward_key, None)
        if reward is None:
            raise KeyError(
                f"cannot compute {return_to_go_key!r}: the data has no reward {reward_key!r}"
            )
        reward = _flat_per_step(reward, n, reward_key).double()
        csum = reward.cumsum(0)
        # sum over [i, end] = csum[end] - csum[i] + r[i]
        rtg = csum[index.end_of] - csum + reward
        data.set(return_to_go_key, rtg.to(torch.float32).unsqueeze(-1))
    return data
