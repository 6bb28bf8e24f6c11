"""Vectorised episode runner shared by the ARS trainer and dataset generation.

Many gymnasium MuJoCo envs are stepped in lock-step in one process and the policy acts on the whole
batch of observations at once (one batched matmul per step for linear policies). Every episode ``j``
is a pure function of its own reset seed and of the policy, so results do not depend on how many
envs run side by side (``n_envs`` only changes speed).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import gymnasium as gym
import numpy as np

__all__ = ["Episode", "RolloutStats", "make_env", "run_episodes", "episode_seed"]


def make_env(env_id: str) -> gym.Env:
    """``gym.make`` without the passive env checker (it only costs time here)."""
    return gym.make(env_id, disable_env_checker=True)


def episode_seed(*key: int) -> int:
    """A 32-bit seed that is a pure function of the integers in ``key``."""
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])


@dataclass
class Episode:
    """One recorded episode: ``observations`` has one more row than ``actions`` (the final one)."""

    index: int
    seed: int
    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: bool
    truncated: bool

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def total_return(self) -> float:
        return float(self.rewards.sum(dtype=np.float64))


@dataclass
class RolloutStats:
    """Per-episode returns and lengths, plus moments of every observation the policies acted on."""

    returns: np.ndarray
    lengths: np.ndarray
    obs_count: int = 0
    obs_sum: np.ndarray | None = None
    obs_sumsq: np.ndarray | None = None
    episodes: list[Episode] = field(default_factory=list)

    @property
    def steps(self) -> int:
        return int(self.lengths.sum())


# policy(obs [W, obs_dim], episode_index [W], t [W]) -> actions [W, act_dim]
PolicyFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def run_episodes(
    env_id: str,
    policy: PolicyFn,
    seeds: Sequence[int],
    *,
    n_envs: int = 16,
    record: bool = False,
    max_steps: int | None = None,
    reward_shift: float = 0.0,
    envs: list[gym.Env] | None = None,
    progress: Callable[[int], None] | None = None,
) -> RolloutStats:
    """Run one episode per entry of ``seeds`` (episode ``j`` is reset with ``seeds[j]``).

    Args:
        env_id: gymnasium id, e.g. ``"Hopper-v5"``.
        policy: batched policy, see ``PolicyFn``; actions are clipped to the action space.
        seeds: reset seed of each episode.
        n_envs: how many envs run in lock-step.
        record: keep every transition (``RolloutStats.episodes``, in episode order).
        max_steps: stop once the episodes ``0..j`` hold at least this many transitions; the last
            kept episode is cut to make the total exact and marked truncated.
        reward_shift: subtracted from every reward in ``returns`` (ARS's survival-bonus shift);
            recorded rewards are never shifted.
        envs: reuse these env instances (at least ``n_envs`` of them).
        progress: called with the number of transitions of each finished step batch.
    """
    n_total = len(seeds)
    if n_total == 0:
        raise ValueError("run_episodes: `seeds` is empty; expected at least one episode seed.")
    n_envs = max(1, min(n_envs, n_total))
    if envs is None:
        envs = [make_env(env_id) for _ in range(n_envs)]
    envs = envs[:n_envs]
    space = envs[0].action_space
    low, high = space.low.astype(np.float64), space.high.astype(np.float64)
    limit = envs[0].spec.max_episode_steps if envs[0].spec is not None else None
    limit = limit or 1000
    obs_dim = envs[0].observation_space.shape[0]

    returns = np.zeros(n_total)
    lengths = np.zeros(n_total, dtype=np.int64)
    obs_sum = np.zeros(obs_dim)
    obs_sumsq = np.zeros(obs_dim)
    obs_count = 0
    recorded: dict[int, Episode] = {}
    buffers: list[dict | None] = [None] * n_envs

    slot_ep = np.full(n_envs, -1, dtype=np.int64)
    slot_t = np.zeros(n_envs, dtype=np.int64)
    obs = np.zeros((n_envs, obs_dim))
    next_ep = 0
    done_steps = 0  # transitions of finished episodes
    inflight_steps = 0

    def start(slot: int) -> None:
        nonlocal next_ep
        j = next_ep
        next_ep += 1
        o, _ = envs[slot].reset(seed=int(seeds[j]))
        slot_ep[slot] = j
        slot_t[slot] = 0
        obs[slot] = o
        if record:
            buffers[slot] = {"obs": [o], "act": [], "rew": []}

    def enough() -> bool:
        return max_steps is not None and done_steps + inflight_steps >= max_steps

    for s in range(n_envs):
        start(s)
    active = np.ones(n_envs, dtype=bool)
    while active.any():
        idx = np.flatnonzero(active)
        act = np.asarray(policy(obs[idx], slot_ep[idx], slot_t[idx]), dtype=np.float64)
        # executed actions are float32 so that the stored (float32) actions replay exactly
        act = np.clip(act, low, high).astype(np.float32)
        o_act = obs[idx]
        obs_sum += o_act.sum(0)
        obs_sumsq += (o_act * o_act).sum(0)
        obs_count += len(idx)
        for row, s in enumerate(idx):
            env = envs[s]
            a = act[row]
            o, r, term, _, _ = env.unwrapped.step(a)
            j = slot_ep[s]
            slot_t[s] += 1
            returns[j] += r - reward_shift
            lengths[j] += 1
            inflight_steps += 1
            if record:
                b = buffers[s]
                b["act"].append(a)
                b["rew"].append(r)
                b["obs"].append(o)
            obs[s] = o
            trunc = slot_t[s] >= limit
            if term or trunc:
                done_steps += lengths[j]
                inflight_steps -= lengths[j]
                if record:
                    b = buffers[s]
                    recorded[j] = Episode(
                        j, int(seeds[j]), np.asarray(b["obs"]), np.asarray(b["act"]),
                        np.asarray(b["rew"]), bool(term), bool(trunc and not term),
                    )
                if next_ep < n_total and not enough():
                    start(s)
                else:
                    active[s] = False
        if progress is not None:
            progress(len(idx))

    stats = RolloutStats(returns, lengths, obs_count, obs_sum, obs_sumsq)
    if record:
        eps = [recorded[j] for j in range(next_ep)]
        if max_steps is not None:
            eps = _cut(eps, max_steps)
        stats.episodes = eps
    return stats


def _cut(episodes: list[Episode], max_steps: int) -> list[Episode]:
    """Keep the shortest prefix of ``episodes`` holding ``max_steps`` transitions, cut the last."""
    out, total = [], 0
    for ep in episodes:
        if total >= max_steps:
            break
        n = len(ep)
        if total + n > max_steps:
            k = max_steps - total
            ep = Episode(
                ep.index, ep.seed, ep.observations[: k + 1], ep.actions[:k], ep.rewards[:k],
                False, True,
            )
            n = k
        out.append(ep)
        total += n
    return out
