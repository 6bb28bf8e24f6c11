"""The policy ARS trains: linear in the normalised observation, with running observation
statistics, and the Gaussian action noise of training, evaluation and the datasets' rollouts."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LinearPolicy"]


@dataclass
class LinearPolicy:
    """``a = M (s - mean) / std`` (clipping to the action bounds is done by the runner)."""

    M: np.ndarray  # [act_dim, obs_dim]
    mean: np.ndarray  # [obs_dim]
    std: np.ndarray  # [obs_dim]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return ((obs - self.mean) / self.std) @ self.M.T


class _RunningMoments:
    def __init__(self, dim: int):
        self.n = 0
        self.sum = np.zeros(dim)
        self.sumsq = np.zeros(dim)

    def add(self, n: int, s: np.ndarray, sq: np.ndarray) -> None:
        self.n += n
        self.sum += s
        self.sumsq += sq

    @property
    def mean(self) -> np.ndarray:
        return self.sum / max(self.n, 1)

    @property
    def std(self) -> np.ndarray:
        if self.n < 2:
            return np.ones_like(self.sum)
        var = np.maximum(self.sumsq / self.n - self.mean**2, 0.0)
        std = np.sqrt(var)
        return np.where(std < 1e-8, 1.0, std)  # constant features are left unscaled


def _with_action_noise(act, seeds, noise: float):
    """Wrap a batched policy ``act(obs, j, t)``: episode ``j`` adds Gaussian action noise of std
    ``noise`` drawn from its own generator, seeded by ``seeds[j]`` (``act`` itself if no noise)."""
    if not noise:
        return act
    rngs = [np.random.default_rng([int(s), 7]) for s in seeds]

    def noisy(o, j, t):
        a = act(o, j, t)
        return a + noise * np.stack([rngs[i].standard_normal(a.shape[-1]) for i in j])

    return noisy
