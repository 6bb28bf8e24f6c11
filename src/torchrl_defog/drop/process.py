"""The drop processes: Bernoulli and Markov (a binary state, a drop probability given it)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import torch

from .._validation import check_rate


class DropProcess:
    """Base class of frame-drop processes.

    A process has a binary state (was the previous frame dropped?) and gives the probability
    that the next frame is dropped given that state. Subclasses implement
    :meth:`drop_probability`; stepping and whole-sequence sampling are derived from it.
    """

    def drop_probability(self, prev_dropped: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    @property
    def drop_rate(self) -> float:
        """Stationary (long-run) fraction of dropped frames."""
        raise NotImplementedError

    @property
    def mean_burst_length(self) -> float:
        """Expected length of a run of consecutive dropped frames (inf if it never ends)."""
        raise NotImplementedError

    # -- env side ---------------------------------------------------------------------------
    def step(self, prev_dropped: torch.Tensor, uniform: torch.Tensor) -> torch.Tensor:
        """One draw per element: ``dropped = uniform < P(drop | prev_dropped)``.

        ``uniform`` holds U[0, 1) samples of the same shape as ``prev_dropped``; passing them in
        (rather than a generator) lets the caller choose how streams are split between sub-envs.
        """
        return uniform < self.drop_probability(prev_dropped.bool())

    # -- dataset side -----------------------------------------------------------------------
    def sample_mask(
        self,
        traj_start: torch.Tensor,
        generator: Optional[torch.Generator] = None,
    ) -> torch.Tensor:
        """Draw a drop mask over a flat dataset in one vectorised pass.

        Args:
            traj_start: bool tensor ``[N]``, True at the first transition of every trajectory
                (``traj_start[0]`` is treated as True). Those frames are never dropped and the
                process restarts there from the "delivered" state.
            generator: the torch generator to draw from (never the global RNG when given).

        Returns:
            bool tensor ``[N]``, True where the frame is dropped.
        """
        traj_start = _as_start(traj_start)
        u = torch.rand(traj_start.shape, generator=generator, device=traj_start.device)
        return self._sequence_from_uniform(traj_start, u)

    def _sequence_from_uniform(self, traj_start: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        p_kd = float(self.drop_probability(torch.zeros((), dtype=torch.bool)))
        p_dd = float(self.drop_probability(torch.ones((), dtype=torch.bool)))
        return markov_sequence(traj_start, u, p_kd, p_dd)


def markov_sequence(traj_start: torch.Tensor, u: torch.Tensor, p_kd, p_dd) -> torch.Tensor:
    """The dropped flags of a two-state chain over a flat dataset, in one vectorised pass.

    ``dropped[t] = u[t] < (p_dd[t] if dropped[t-1] else p_kd[t])``, restarting "delivered" at
    every trajectory start (never dropped). ``p_kd`` / ``p_dd`` are floats or ``[N]`` tensors
    (probabilities that change along the sequence, e.g. a rate per trajectory).
    """
    # Each step is a map f_t: {kept, dropped} -> {kept, dropped} decided by u_t:
    #   f_t(kept) = u_t < p_kd, f_t(dropped) = u_t < p_dd.
    # Where f_t(kept) == f_t(dropped) the state no longer depends on the past ("constant"
    # steps); elsewhere f_t is the identity (p_kd <= u < p_dd) or the negation
    # (p_dd <= u < p_kd). The state at t is the value of the last constant step at or before
    # t, xor the parity of negations since then. Trajectory starts are constant "kept".
    from_kept = u < p_kd
    from_dropped = u < p_dd
    constant = (from_kept == from_dropped) | traj_start
    const_value = from_kept & ~traj_start
    negate = (~constant) & from_kept  # f(kept)=1, f(dropped)=0
    n = u.shape[0]
    idx = torch.arange(n, device=u.device)
    last_const = torch.where(constant, idx, torch.full_like(idx, -1)).cummax(0).values
    # traj_start[0] is constant, so last_const >= 0 everywhere.
    value = const_value[last_const]
    if bool(negate.any()):
        neg_count = negate.long().cumsum(0)
        parity = (neg_count - neg_count[last_const]) % 2
        value = value ^ parity.bool()
    return value


@dataclass(frozen=True)
class BernoulliDrop(DropProcess):
    """Independent drops: each frame is dropped with probability ``p`` (the paper's default).

    Examples:
        >>> import torch
        >>> from torchrl_defog import BernoulliDrop
        >>> proc = BernoulliDrop(0.8)
        >>> start = torch.zeros(10_000, dtype=torch.bool); start[0] = True
        >>> mask = proc.sample_mask(start, torch.Generator().manual_seed(0))
        >>> bool(mask[0]), abs(mask[1:].float().mean().item() - 0.8) < 0.02
        (False, True)
    """

    p: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "p", check_rate(self.p, "p"))

    def drop_probability(self, prev_dropped: torch.Tensor) -> torch.Tensor:
        return torch.full(prev_dropped.shape, self.p, dtype=torch.float32, device=prev_dropped.device)

    @property
    def drop_rate(self) -> float:
        return self.p

    @property
    def mean_burst_length(self) -> float:
        return math.inf if self.p >= 1.0 else 1.0 / (1.0 - self.p)

    def with_rate(self, p: float) -> "BernoulliDrop":
        return BernoulliDrop(p)


@dataclass(frozen=True)
class MarkovDrop(DropProcess):
    """Two-state Markov drops (the paper's Appendix C.2): bursts of consecutive lost frames.

    Args:
        p_keep_to_drop: probability that a frame is dropped when the previous one was delivered.
        p_drop_to_drop: probability that a frame is dropped when the previous one was dropped.
            The mean burst length is ``1 / (1 - p_drop_to_drop)``; with both probabilities equal
            this is a :class:`BernoulliDrop`.

    Examples:
        >>> from torchrl_defog import MarkovDrop
        >>> proc = MarkovDrop(0.2, 0.9)
        >>> round(proc.drop_rate, 3), round(proc.mean_burst_length, 1)
        (0.667, 10.0)
    """

    p_keep_to_drop: float = 0.5
    p_drop_to_drop: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "p_keep_to_drop", check_rate(self.p_keep_to_drop, "p_keep_to_drop"))
        object.__setattr__(self, "p_drop_to_drop", check_rate(self.p_drop_to_drop, "p_drop_to_drop"))

    def drop_probability(self, prev_dropped: torch.Tensor) -> torch.Tensor:
        return torch.where(
            prev_dropped.bool(),
            torch.tensor(self.p_drop_to_drop, dtype=torch.float32, device=prev_dropped.device),
            torch.tensor(self.p_keep_to_drop, dtype=torch.float32, device=prev_dropped.device),
        )

    @property
    def drop_rate(self) -> float:
        a, b = self.p_keep_to_drop, 1.0 - self.p_drop_to_drop
        if a + b == 0.0:
            return 0.0  # never leaves the delivered state it starts in
        return a / (a + b)

    @property
    def mean_burst_length(self) -> float:
        return math.inf if self.p_drop_to_drop >= 1.0 else 1.0 / (1.0 - self.p_drop_to_drop)


def as_drop_process(
    drop_rate: Optional[float] = None, process: Optional[DropProcess] = None
) -> DropProcess:
    """Resolve the ``drop_rate=`` / ``process=`` pair that public constructors accept."""
    if process is not None:
        if not isinstance(process, DropProcess):
            raise TypeError(
                f"process must be a DropProcess (e.g. BernoulliDrop, MarkovDrop), got {type(process).__name__}"
            )
        return process
    if drop_rate is None:
        raise ValueError("one of drop_rate or process must be given")
    return BernoulliDrop(check_rate(drop_rate, "drop_rate"))


def _as_start(traj_start: torch.Tensor) -> torch.Tensor:
    traj_start = torch.as_tensor(traj_start)
    if traj_start.dtype != torch.bool:
        raise TypeError(f"traj_start must be a bool tensor, got dtype {traj_start.dtype}")
    if traj_start.ndim != 1:
        raise ValueError(f"traj_start must be 1-D [N], got shape {tuple(traj_start.shape)}")
    if traj_start.numel() == 0:
        raise ValueError("traj_start is empty: cannot draw a drop mask over an empty dataset")
    if not bool(traj_start[0]):
        traj_start = traj_start.clone()
        traj_start[0] = True
    return traj_start
