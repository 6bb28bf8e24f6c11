"""Drop-rate schedules of the dataset side, and processes and schedules as plain data (checkpoints)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

from .._validation import check_rate
from .process import BernoulliDrop, DropProcess, MarkovDrop, as_drop_process
from .random_rate import RandomRateDrop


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
    """A :class:`BernoulliDrop` / :class:`MarkovDrop` / :class:`RandomRateDrop` as a dict of
    numbers (``None`` otherwise)."""
    if isinstance(process, RandomRateDrop):
        return {"type": "random_rate", "low": process.low, "high": process.high, "window": process.window,
                "burst_length": process.burst_length}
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
    if state["type"] == "random_rate":
        return RandomRateDrop(state["low"], state["high"], state["window"], state["burst_length"])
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
