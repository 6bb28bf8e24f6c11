"""A drop process whose rate is itself random: one rate per trajectory (or per window of steps).

A user rarely knows the loss rate of the link a robot will meet. Training on one constant rate
fits the model to that rate; :class:`RandomRateDrop` draws the rate of each trajectory (dataset
side) or episode (env side) from ``U[low, high]`` and drops frames at that rate within it, so one
model sees every rate of the range.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch

from .._validation import check_rate
from .counter import SPLITMIX_GOLDEN, counter_uniform, splitmix64_int
from .process import DropProcess, _as_start, markov_sequence

__all__ = ["RandomRateDrop", "RATE_STREAM_SALT"]

#: XOR-ed into a sub-env's stream id for the draws of its episode rates (env side), so the
#: rate draws never share a stream with the per-step drop draws.
RATE_STREAM_SALT = SPLITMIX_GOLDEN >> 1
_MASK32 = (1 << 32) - 1


@dataclass(frozen=True)
class RandomRateDrop(DropProcess):
    """Drops at a rate drawn per trajectory from ``U[low, high]``: one model for every rate.

    Dataset side (:meth:`sample_mask`): each trajectory (or, with ``window``, each block of
    ``window`` steps counted from the trajectory's start) gets a rate ``r ~ U[low, high]``,
    drawn anew with every mask; within it frames are dropped independently with probability
    ``r`` (Bernoulli), or, with ``burst_length``, by the two-state Markov chain whose bursts last
    ``burst_length`` steps on average and whose long-run rate is ``r`` (where a rate cannot be
    reached with that burst length, every delivered frame is followed by a drop). The first
    frame of every trajectory is delivered.

    Env side (:class:`~torchrl_defog.envs.FrameDropTransform`): the same process gives each
    episode of each sub-env its own rate (a pure function of the transform's seed, the
    sub-env's stream and the episode), so an evaluation can model a link whose rate is unknown.

    Args:
        low, high: the range of rates, ``0 <= low <= high <= 1``.
        window: re-draw the rate every ``window`` steps within a trajectory / episode
            (``None``: one rate per trajectory).
        burst_length: mean length of a run of dropped frames (``>= 1``; ``None``: Bernoulli
            drops within the rate).

    Examples:
        >>> import torch
        >>> from torchrl_defog import RandomRateDrop
        >>> proc = RandomRateDrop(0.0, 1.0)
        >>> start = torch.zeros(4000, dtype=torch.bool); start[::200] = True   # 20 trajectories
        >>> mask = proc.sample_mask(start, torch.Generator().manual_seed(0))
        >>> bool(mask[start].any())                    # trajectory starts are delivered
        False
        >>> rates = mask.view(20, 200)[:, 1:].float().mean(1)
        >>> float(rates.min()) < 0.2 and float(rates.max()) > 0.8   # one rate per trajectory
        True
        >>> proc.drop_rate
        0.5
    """

    low: float = 0.0
    high: float = 1.0
    window: Optional[int] = None
    burst_length: Optional[float] = None

    def __post_init__(self):
        object.__setattr__(self, "low", check_rate(self.low, "low"))
        object.__setattr__(self, "high", check_rate(self.high, "high"))
        if self.low > self.high:
            raise ValueError(f"RandomRateDrop: low must be <= high, got low={self.low!r}, high={self.high!r}")
        if self.window is not None:
            if isinstance(self.window, bool) or int(self.window) != self.window or self.window < 1:
                raise ValueError(f"RandomRateDrop: window must be an integer >= 1 or None, got {self.window!r}")
            object.__setattr__(self, "window", int(self.window))
        if self.burst_length is not None:
            b = float(self.burst_length)
            if not (math.isfinite(b) and b >= 1.0):
                raise ValueError(f"RandomRateDrop: burst_length must be a finite number >= 1 or None, "
                                 f"got {self.burst_length!r}")
            object.__setattr__(self, "burst_length", b)

    # -- the rate and what it implies --------------------------------------------------------
    def rate_from_uniform(self, u: torch.Tensor) -> torch.Tensor:
        """Rates (float64) from U[0, 1) draws: ``low + (high - low) * u``."""
        return self.low + (self.high - self.low) * u.to(torch.float64)

    def probabilities(self, rate: torch.Tensor):
        """``(p_kd, p_dd)`` (float64, shaped as ``rate``): the drop probability after a
        delivered and after a dropped frame for a chain of long-run rate ``rate``."""
        rate = torch.as_tensor(rate, dtype=torch.float64)
        if self.burst_length is None:
            return rate, rate
        p_dd = torch.full_like(rate, 1.0 - 1.0 / self.burst_length)
        stay = 1.0 - p_dd  # P(drop -> kept)
        # stationary rate a / (a + stay) = r  <=>  a = r * stay / (1 - r)
        p_kd = torch.where(rate < 1.0, rate * stay / (1.0 - rate).clamp_min(1e-300), torch.ones_like(rate))
        return p_kd.clamp(0.0, 1.0), p_dd

    def drop_probability(self, prev_dropped: torch.Tensor, rate: Optional[torch.Tensor] = None) -> torch.Tensor:
        """P(drop | previous frame dropped) at ``rate`` (required: the rate is per trajectory)."""
        if rate is None:
            raise TypeError(
                "RandomRateDrop.drop_probability needs the trajectory's rate (rate=...): the rate is drawn "
                "per trajectory / episode; use sample_mask (datasets) or FrameDropTransform (envs)"
            )
        p_kd, p_dd = self.probabilities(rate)
        return torch.where(prev_dropped.bool(), p_dd, p_kd).to(torch.float32)

    def step(self, prev_dropped: torch.Tensor, uniform: torch.Tensor, rate: Optional[torch.Tensor] = None):
        """One draw per element at each element's ``rate`` (see :meth:`DropProcess.step`)."""
        return uniform < self.drop_probability(prev_dropped, rate)

    @property
    def drop_rate(self) -> float:
        """The mean of the rates (the long-run fraction of dropped frames, Bernoulli drops)."""
        return 0.5 * (self.low + self.high)

    @property
    def mean_burst_length(self) -> float:
        """``burst_length``, or for Bernoulli drops the mean of ``1 / (1 - r)`` over the range."""
        if self.burst_length is not None:
            return self.burst_length
        if self.high >= 1.0:
            return math.inf
        if self.high == self.low:
            return 1.0 / (1.0 - self.low)
        return (math.log1p(-self.low) - math.log1p(-self.high)) / (self.high - self.low)

    # -- dataset side ------------------------------------------------------------------------
    def segments(self, traj_start: torch.Tensor) -> torch.Tensor:
        """int64 ``[N]``: the index of each transition's rate (its trajectory, or its window)."""
        traj_start = _as_start(traj_start)
        seg_start = traj_start
        if self.window is not None:
            idx = torch.arange(traj_start.numel(), device=traj_start.device)
            first = torch.where(traj_start, idx, torch.zeros_like(idx)).cummax(0).values
            seg_start = traj_start | ((idx - first) % self.window == 0)
        return seg_start.long().cumsum(0) - 1

    def sample_mask(self, traj_start: torch.Tensor, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Draw the rates (one per trajectory / window), then the drops: one vectorised pass
        (see :meth:`DropProcess.sample_mask`; both draws come from ``generator``)."""
        traj_start = _as_start(traj_start)
        seg = self.segments(traj_start)
        n_seg = int(seg[-1]) + 1
        rates = self.rate_from_uniform(torch.rand(n_seg, generator=generator, device=traj_start.device))
        p_kd, p_dd = self.probabilities(rates)
        u = torch.rand(traj_start.shape, generator=generator, device=traj_start.device)
        p_kd, p_dd = p_kd.to(torch.float32)[seg], p_dd.to(torch.float32)[seg]
        return markov_sequence(traj_start, u, p_kd, p_dd)

    # -- env side ----------------------------------------------------------------------------
    def rate_key(self, counter):
        """The draw counter of the rate in force at step counter ``counter`` (int or int64
        tensor: ``episode << 32 | step``, as :class:`~torchrl_defog.envs.FrameDropTransform`
        counts): the episode, and with ``window`` the window within it."""
        if self.window is None:
            return (counter >> 32) << 32
        return ((counter >> 32) << 32) | ((counter & _MASK32) // self.window)

    def env_probabilities(self, seed: int, streams: torch.Tensor, counter: torch.Tensor):
        """``(p_kd, p_dd)`` (float32, shaped as ``counter``) of each sub-env's current episode."""
        u = counter_uniform(seed, streams ^ RATE_STREAM_SALT, self.rate_key(counter))
        p_kd, p_dd = self.probabilities(self.rate_from_uniform(u))
        return p_kd.to(torch.float32), p_dd.to(torch.float32)

    def env_probabilities_int(self, rate_hash: int, counter: int):
        """:meth:`env_probabilities` of one sub-env in plain Python (the same float32 values);
        ``rate_hash`` is ``splitmix64(splitmix64(seed) ^ (stream ^ RATE_STREAM_SALT))``."""
        u = (splitmix64_int(rate_hash ^ self.rate_key(counter)) >> 40) * (1.0 / (1 << 24))
        rate = self.low + (self.high - self.low) * u
        p_kd, p_dd = self.probabilities(torch.tensor(rate, dtype=torch.float64))
        return float(p_kd.to(torch.float32)), float(p_dd.to(torch.float32))
