"""Drop processes and drop-span arithmetic: the one vocabulary of frame dropping.

The same objects drive the env side (:class:`~torchrl_defog.envs.FrameDropTransform`, one
draw per step and sub-env) and the dataset side (:class:`~torchrl_defog.data.FrameDropSampler`,
one vectorised draw over the whole offline dataset), so a model is trained and tested under one
definition of "a frame was dropped".

Conventions (paper, section 3.1 and 3.2.2):

- ``dropped[t]`` is True when frame ``t`` is not delivered; the first frame of every episode /
  trajectory is always delivered.
- the drop span ``k_t`` is the number of steps since the last delivered frame: 0 for a delivered
  frame, so a keep/drop pattern K, D, D, K, D gives spans 0, 1, 2, 0, 1.

Everything here is pure torch and never touches the global RNG.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Union

import torch

from ._validation import check_rate

__all__ = [
    "DropProcess",
    "BernoulliDrop",
    "MarkovDrop",
    "as_drop_process",
    "check_rate",
    "last_kept_index",
    "drop_spans",
    "arrival_spans",
    "counter_uniform",
    "ConstantDropRate",
    "LinearDropRate",
    "as_drop_schedule",
    "drop_schedule",
    "drop_process_to_state",
    "drop_process_from_state",
    "drop_schedule_to_state",
    "drop_schedule_from_state",
]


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
        # Each step is a map f_t: {kept, dropped} -> {kept, dropped} decided by u_t:
        #   f_t(kept) = u_t < p_kd, f_t(dropped) = u_t < p_dd.
        # Where f_t(kept) == f_t(dropped) the state no longer depends on the past ("constant"
        # steps); elsewhere f_t is the identity (p_kd <= u < p_dd) or the negation
        # (p_dd <= u < p_kd). The state at t is the value of the last constant step at or before
        # t, xor the parity of negations since then. Trajectory starts are constant "kept".
        p_kd = float(self.drop_probability(torch.zeros((), dtype=torch.bool)))
        p_dd = float(self.drop_probability(torch.ones((), dtype=torch.bool)))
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


def last_kept_index(dropped: torch.Tensor, traj_start: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Index of the last delivered frame at or before each position of a flat sequence.

    Trajectory starts count as delivered, so the result never crosses a trajectory start.
    """
    dropped = torch.as_tensor(dropped).bool()
    kept = ~dropped
    if traj_start is not None:
        kept = kept | _as_start(traj_start)
    else:
        kept = kept.clone()
        kept[0] = True
    idx = torch.arange(kept.shape[0], device=kept.device)
    return torch.where(kept, idx, torch.full_like(idx, -1)).cummax(0).values


def drop_spans(dropped: torch.Tensor, traj_start: Optional[torch.Tensor] = None) -> torch.Tensor:
    """Drop span of every position (int64): ``i - last_kept_index(i)``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.drop import drop_spans
        >>> drop_spans(torch.tensor([False, True, True, False, True])).tolist()
        [0, 1, 2, 0, 1]
    """
    last = last_kept_index(dropped, traj_start)
    return torch.arange(last.shape[0], device=last.device) - last


# -- late frames as drop spans -------------------------------------------------------------
def arrival_spans(
    delay: torch.Tensor,
    traj_start: Optional[torch.Tensor] = None,
    dropped: Optional[torch.Tensor] = None,
) -> torch.Tensor:
    """Age of the newest arrived frame at every step of a flat sequence of trajectories.

    A frame ``j`` sent with delay ``d_j`` arrives at step ``j + d_j`` (a lost frame never
    arrives). At step ``i`` an agent holds the newest frame that has arrived by then,
    ``j*(i) = max{j <= i : j + d_j <= i}``, and sees it with age ``i - j*(i)``: to DeFog that age
    is the drop span (a frame delivered ``a`` steps late is a span of ``a``; a lost frame is a
    span that keeps growing). The first frame of every trajectory is delivered on time. With all
    delays 0 this is exactly :func:`drop_spans`.

    Args:
        delay (int64 ``[N]``): delay of each frame, ``>= 0``.
        traj_start (bool ``[N]``, optional): first step of each trajectory (its frame arrives at
            once, whatever its delay). Defaults to index 0 only.
        dropped (bool ``[N]``, optional): frames that never arrive (trajectory starts excepted).

    Returns:
        int64 ``[N]``: the span at each step; the state and return-to-go an agent sees at step
        ``i`` are the ones stored at ``i - span[i]``.

    Examples:
        >>> import torch
        >>> from torchrl_defog.drop import arrival_spans
        >>> # frame 1 is 2 steps late (arrives at 3), frame 2 on time, frame 4 lost
        >>> arrival_spans(torch.tensor([0, 2, 0, 0, 0, 0]), dropped=torch.tensor([0, 0, 0, 0, 1, 0]).bool())
        tensor([0, 1, 0, 0, 1, 0])
    """
    delay = torch.as_tensor(delay, dtype=torch.long)
    if delay.ndim != 1:
        raise ValueError(f"delay must be [N], got shape {tuple(delay.shape)}.")
    n = delay.numel()
    if n and bool(delay.min() < 0):
        raise ValueError(f"delay must be >= 0, got min {int(delay.min())}.")
    idx = torch.arange(n, device=delay.device)
    if traj_start is None:
        traj_start = idx == 0
    traj_start = torch.as_tensor(traj_start, dtype=torch.bool, device=delay.device).reshape(n).clone()
    if n:
        traj_start[0] = True
    arrival = idx + delay.masked_fill(traj_start, 0)
    if dropped is not None:
        dropped = torch.as_tensor(dropped, dtype=torch.bool, device=delay.device).reshape(n)
        arrival = torch.where(dropped & ~traj_start, torch.full_like(arrival, torch.iinfo(torch.long).max), arrival)
    # newest[i] = max{j <= i : arrival[j] <= i}: frames arriving at step s, scattered at s, then a
    # running maximum (a trajectory's start frame arrives at its own index, so maxima never cross
    # from one trajectory into the next)
    newest = torch.full((n,), -1, dtype=torch.long, device=delay.device)
    ok = arrival < n
    newest.scatter_reduce_(0, arrival[ok], idx[ok], reduce="amax")
    newest = torch.cummax(newest, 0).values
    return idx - newest


# -- counter-based uniforms ----------------------------------------------------------------
_MASK64 = (1 << 64) - 1
# splitmix64 constants (unsigned); the tensor path uses their int64 two's-complement form
SPLITMIX_GOLDEN = 0x9E3779B97F4A7C15
SPLITMIX_M1 = 0xBF58476D1CE4E5B9
SPLITMIX_M2 = 0x94D049BB133111EB


def _to_signed(x: int) -> int:
    x &= _MASK64
    return x - (1 << 64) if x >= (1 << 63) else x


_GOLDEN = _to_signed(SPLITMIX_GOLDEN)
_M1 = _to_signed(SPLITMIX_M1)
_M2 = _to_signed(SPLITMIX_M2)


def splitmix64_int(x: int) -> int:
    """splitmix64 on a Python int (unsigned 64-bit): the same values as the tensor path of
    :func:`counter_uniform`, for per-step draws of a few sub-envs without tensor overhead."""
    z = (x + SPLITMIX_GOLDEN) & _MASK64
    z = ((z ^ (z >> 30)) * SPLITMIX_M1) & _MASK64
    z = ((z ^ (z >> 27)) * SPLITMIX_M2) & _MASK64
    return z ^ (z >> 31)


def _lsr(x: torch.Tensor, k: int) -> torch.Tensor:
    return (x >> k) & ((1 << (64 - k)) - 1)


def _splitmix64(x: torch.Tensor) -> torch.Tensor:
    z = x + _GOLDEN
    z = (z ^ _lsr(z, 30)) * _M1
    z = (z ^ _lsr(z, 27)) * _M2
    return z ^ _lsr(z, 31)


def counter_uniform(seed, stream, counter) -> torch.Tensor:
    """Uniform U[0, 1) floats that are a pure function of ``(seed, stream, counter)``.

    A counter-based generator (splitmix64 hashing): each sub-env / episode gets its own stream
    and each step its own counter, so draws do not depend on how many envs are batched together,
    on their order, or on the global torch RNG. All arguments broadcast; int64 tensors or ints.
    """
    seed = torch.as_tensor(seed, dtype=torch.int64)
    stream = torch.as_tensor(stream, dtype=torch.int64)
    counter = torch.as_tensor(counter, dtype=torch.int64)
    h = _splitmix64(_splitmix64(_splitmix64(seed) ^ stream) ^ counter)
    return _lsr(h, 40).to(torch.float32) * (1.0 / (1 << 24))


# -- drop-rate schedules (dataset side) ---------------------------------------------------
@dataclass(frozen=True)
class ConstantDropRate:
    """The drop process does not change during training."""

    process: DropProcess

    def __call__(self, n_updates: int) -> DropProcess:
        return self.process


@dataclass(frozen=True)
class LinearDropRate:
    """Bernoulli rate moving linearly from ``start`` to ``end`` over ``n_updates`` mask draws.

    Used for Atari in the paper (0 to 0.8). After ``n_updates`` the rate stays at ``end``.

    Examples:
        >>> from torchrl_defog.drop import LinearDropRate
        >>> sched = LinearDropRate(0.0, 0.8, 4)
        >>> [round(sched(i).p, 2) for i in range(6)]
        [0.0, 0.2, 0.4, 0.6, 0.8, 0.8]
    """

    start: float
    end: float
    n_updates: int

    def __post_init__(self):
        check_rate(self.start, "start")
        check_rate(self.end, "end")
        if int(self.n_updates) < 1:
            raise ValueError(f"n_updates must be >= 1, got {self.n_updates!r}")

    def __call__(self, n_updates: int) -> BernoulliDrop:
        frac = min(max(n_updates, 0) / self.n_updates, 1.0)
        return BernoulliDrop(self.start + (self.end - self.start) * frac)


def as_drop_schedule(schedule: Union[None, float, DropProcess, ConstantDropRate, LinearDropRate]):
    """A schedule (callable ``n_mask_draws -> DropProcess``) from a rate, a process or a schedule."""
    if isinstance(schedule, (ConstantDropRate, LinearDropRate)):
        return schedule
    if isinstance(schedule, DropProcess):
        return ConstantDropRate(schedule)
    if callable(schedule):
        return schedule
    return ConstantDropRate(BernoulliDrop(check_rate(schedule, "drop_rate")))


def drop_schedule(drop_rate=None, process: Optional[DropProcess] = None):
    """A schedule from the ``drop_rate=`` / ``process=`` pair that the sampler accepts: a rate, a
    process or a schedule as ``drop_rate``, or a process as ``process`` (at most one of them;
    neither: rate 0)."""
    if process is not None and drop_rate is not None:
        raise ValueError(
            f"give drop_rate or process, not both (got drop_rate={drop_rate!r}, process={process!r})"
        )
    if process is not None:
        return ConstantDropRate(as_drop_process(process=process))
    return as_drop_schedule(0.0 if drop_rate is None else drop_rate)


# -- processes and schedules as plain data (checkpoints) ----------------------------------
def drop_process_to_state(process) -> Optional[dict]:
    """A :class:`BernoulliDrop` / :class:`MarkovDrop` as a dict of numbers (``None`` otherwise)."""
    if isinstance(process, BernoulliDrop):
        return {"type": "bernoulli", "p": process.p}
    if isinstance(process, MarkovDrop):
        return {"type": "markov", "p_keep_to_drop": process.p_keep_to_drop, "p_drop_to_drop": process.p_drop_to_drop}
    return None


def drop_process_from_state(state: Optional[dict]) -> Optional[DropProcess]:
    """The inverse of :func:`drop_process_to_state`."""
    if state is None:
        return None
    if state["type"] == "bernoulli":
        return BernoulliDrop(state["p"])
    return MarkovDrop(state["p_keep_to_drop"], state["p_drop_to_drop"])


def drop_schedule_to_state(schedule) -> Optional[dict]:
    """A :class:`LinearDropRate`, or a :class:`ConstantDropRate` of a saveable process, as a dict
    of numbers (``None`` otherwise, e.g. for a custom callable)."""
    if isinstance(schedule, LinearDropRate):
        return {"type": "linear", "start": schedule.start, "end": schedule.end, "n_updates": schedule.n_updates}
    if isinstance(schedule, ConstantDropRate):
        process = drop_process_to_state(schedule.process)
        return None if process is None else {"type": "constant", "process": process}
    return None


def drop_schedule_from_state(state: Optional[dict]):
    """The inverse of :func:`drop_schedule_to_state`."""
    if state is None:
        return None
    if state["type"] == "linear":
        return LinearDropRate(state["start"], state["end"], state["n_updates"])
    return ConstantDropRate(drop_process_from_state(state["process"]))
