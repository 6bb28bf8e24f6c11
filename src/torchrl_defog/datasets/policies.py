"""The shipped ARS behaviour policies (``policies/<env>.npz``) and the per-level behaviour rules."""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .ars_policy import LinearPolicy
from .registry import env_entry

__all__ = ["POLICY_DIR", "PolicyRecord", "load_policy_record"]

POLICY_DIR = Path(__file__).parent / "policies"


@dataclass(frozen=True)
class PolicyRecord:
    """Everything shipped for one env: expert, medium, and the medium-replay checkpoints."""

    env: str
    expert: LinearPolicy
    medium: LinearPolicy
    replay_M: np.ndarray  # [C, act_dim, obs_dim], the policy of each ARS iteration before medium
    replay_mean: np.ndarray  # [C, obs_dim]
    replay_std: np.ndarray  # [C, obs_dim]
    replay_length: np.ndarray  # [C] mean episode length the trainer saw at each iteration
    meta: dict

    @property
    def replay_noise(self) -> float:
        return float(self.meta["replay_noise"])

    @property
    def replay_action_noise(self) -> float:
        return float(self.meta.get("replay_action_noise", 0.0))

    @property
    def replay_episodes_per_iteration(self) -> int:
        return int(self.meta["replay_episodes_per_iteration"])


@lru_cache(maxsize=None)
def _load(path: str, env: str) -> PolicyRecord:
    with np.load(path) as z:
        def lin(prefix):
            return LinearPolicy(
                z[f"{prefix}_M"].astype(np.float64),
                z[f"{prefix}_mean"].astype(np.float64),
                z[f"{prefix}_std"].astype(np.float64),
            )

        return PolicyRecord(
            env, lin("expert"), lin("medium"),
            z["replay_M"].astype(np.float64), z["replay_mean"].astype(np.float64),
            z["replay_std"].astype(np.float64), z["replay_length"].astype(np.float64),
            json.loads(str(z["meta"])),
        )


def load_policy_record(env: str, path: str | Path | None = None) -> PolicyRecord:
    """Load the behaviour policies of ``env`` (shipped file unless ``path`` is given)."""
    entry = env_entry(env)
    p = Path(path) if path is not None else POLICY_DIR / f"{entry.name}.npz"
    if not p.is_file():
        raise FileNotFoundError(
            f"no behaviour-policy file for env {entry.name!r} at {p}; rebuild it with "
            f"`defog ars --env {entry.name}`"
        )
    return _load(str(p.resolve()), entry.name)
