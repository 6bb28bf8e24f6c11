"""D4RL-like datasets from the shipped ARS behaviour policies, written as real Minari datasets.

Levels (mirroring D4RL):

- ``expert``: the final ARS policy, Gaussian action noise of std ``ACTION_NOISE``;
- ``medium``: an ARS checkpoint scoring about 1/3 to 1/2 of the expert, same noise;
- ``medium-replay``: what the trainer rolled out before reaching medium level: episode ``j`` of
  ``E`` replays the policy of ARS iteration ``floor(j * C / E)`` perturbed, as in training, by
  ``nu * delta`` with ``delta ~ N(0, I)`` (by default ``E`` = the trainer's own episode count);
- ``random``: actions uniform in the action box.

Everything is a pure function of ``seed``: episode ``j`` is reset with a seed derived from
``(seed, level, j)`` and draws its noise from its own generator.
"""
from __future__ import annotations

import errno
import math
import os
import shutil
import time
import uuid
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.minari import datasets_root, minari_root_env
from ..lock import dataset_lock
from .policies import PolicyRecord, load_policy_record
from .registry import ACTION_NOISE, LEVELS, check_level, env_entry, normalized_score
from .rollout import Episode, episode_seed, make_env, run_episodes

__all__ = [
    "ACTION_NOISE",
    "DEFAULT_STEPS",
    "MEDIUM_REPLAY_MAX_STEPS",
    "TINY",
    "CollectResult",
    "collect_dataset",
    "generate_dataset",
    "dataset_id_for",
    "datasets_root",
    "write_minari_dataset",
]

DEFAULT_STEPS = {"expert": 200_000, "medium": 200_000, "random": 200_000}
# medium-replay defaults to the trainer's own history, subsampled if it holds more steps than this
MEDIUM_REPLAY_MAX_STEPS = 300_000
TINY = {"episodes": 2, "steps": 300}  # the "tiny" preset used by tests
_LEVEL_CODE = {lvl: i for i, lvl in enumerate(LEVELS)}


def dataset_id_for(env: str, level: str) -> str:
    """``defog/<env>/<level>-v0``."""
    return f"defog/{env_entry(env).name}/{check_level(level)}-v0"


class _Seeds:
    """Lazy sequence of per-episode reset seeds."""

    def __init__(self, key: tuple[int, ...], n: int):
        self.key, self.n = key, n

    def __len__(self):
        return self.n

    def __getitem__(self, j):
        return episode_seed(*self.key, j)


class _Behaviour:
    """Batched behaviour policy of one level; per-episode state is created on first use."""

    def __init__(self, level, record: PolicyRecord | None, space, seed: int, n_episodes: int):
        self.level, self.record, self.seed = level, record, seed
        self.low, self.high = space.low.astype(np.float64), space.high.astype(np.float64)
        self.act_dim = space.shape[0]
        self.n_episodes = n_episodes
        self.rngs: dict[int, np.random.Generator] = {}
        self.mats: dict[int, tuple] = {}

    def rng(self, j: int) -> np.random.Generator:
        g = self.rngs.get(j)
        if g is None:
            g = np.random.default_rng([self.seed, _LEVEL_CODE[self.level], j, 1])
            self.rngs[j] = g
        return g

    def checkpoint(self, j: int) -> int:
        c = len(self.record.replay_M)
        return min(j * c // self.n_episodes, c - 1)

    def _replay_policy(self, j: int):
        p = self.mats.get(j)
        if p is None:
            r, c = self.record, self.checkpoint(j)
            delta = self.rng(j).standard_normal(r.replay_M[c].shape)
            p = (r.replay_M[c] + r.replay_noise * delta, r.replay_mean[c], r.replay_std[c])
            self.mats[j] = p
        return p

    def __call__(self, obs, js, ts):
        if self.level == "random":
            return np.stack([self.rng(j).uniform(self.low, self.high) for j in js])
        if self.level == "medium-replay":
            pols = [self._replay_policy(j) for j in js]
            M = np.stack([p[0] for p in pols])
            z = (obs - np.stack([p[1] for p in pols])) / np.stack([p[2] for p in pols])
            a = np.einsum("wao,wo->wa", M, z)
            noise = self.record.replay_action_noise  # the trainer's rollouts' action noise, if any
        else:
            pol = self.record.expert if self.level == "expert" else self.record.medium
            a, noise = pol(obs), ACTION_NOISE
        if noise:
            a = a + noise * np.stack([self.rng(j).standard_normal(self.act_dim) for j in js])
        return a


@dataclass
class CollectResult:
    """What ``collect_dataset`` wrote."""

    dataset_id: str
    path: Path
    env: str
    level: str
    seed: int
    episodes: int
    transitions: int
    mean_return: float
    normalized_score: float
    seconds: float


def _check_size(name, value):
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
    return int(value)


def _plan(level, record, episodes, steps, size):
    """Number of episodes (and a step cap) to roll out for a level."""
    if size not in ("default", "tiny"):
        raise ValueError(f"unknown size preset {size!r}; expected 'default' or 'tiny'")
    episodes, steps = _check_size("episodes", episodes), _check_size("steps", steps)
    if episodes is not None and steps is not None:
        raise ValueError("pass either `episodes` or `steps`, not both")
    if episodes is None and steps is None:
        if size == "tiny":
            steps = TINY["steps"]
        elif level == "medium-replay":
            per_it = record.replay_episodes_per_iteration
            if per_it * record.replay_length.sum() <= MEDIUM_REPLAY_MAX_STEPS:
                episodes = len(record.replay_M) * per_it
            else:  # a long history is subsampled evenly down to MEDIUM_REPLAY_MAX_STEPS
                steps = MEDIUM_REPLAY_MAX_STEPS
        else:
            steps = DEFAULT_STEPS[level]
    if episodes is not None:
        return episodes, episodes, None
    if level == "medium-replay":
        # spread the history over as many episodes as the trainer's lengths say fill `steps`
        planned = max(1, math.ceil(1.05 * steps / max(record.replay_length.mean(), 1.0)))
    else:
        planned = steps
    return planned, planned + steps, steps


def _check_finite(episodes: list[Episode]) -> None:
    for ep in episodes:
        for name, arr in (("observations", ep.observations), ("actions", ep.actions),
                          ("rewards", ep.rewards)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"episode {ep.index}: non-finite values in {name}")


def write_minari_dataset(
    dataset_id: str,
    episodes: list[Episode],
    env_id: str,
    *,
    root: str | os.PathLike | None = None,
    metadata: dict | None = None,
    overwrite: bool = False,
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
    algorithm_name: str | None = None,
    description: str | None = None,
) -> Path:
    """Write ``episodes`` as a Minari (hdf5) dataset under ``root``; returns its directory.

    The dataset is built in a hidden staging directory of ``root`` and moved into place with one
    ``rename``: an interrupted write never leaves a dataset Minari or the loader would accept.
    ``metadata`` is stored under the ``"defog"`` key of Minari's metadata.
    """
    import minari
    from minari.data_collector import EpisodeBuffer

    if not episodes:
        raise ValueError(f"{dataset_id}: no episodes to write")
    _check_finite(episodes)
    for ep in episodes:
        if len(ep) == 0:
            raise ValueError(f"{dataset_id}: episode {ep.index} is empty")
    root = datasets_root(root)
    final = root / dataset_id
    if final.exists() and not overwrite:
        raise FileExistsError(
            f"a dataset already exists at {final}; pass overwrite=True (CLI: --overwrite)"
        )
    root.mkdir(parents=True, exist_ok=True)
    staging = root / f".defog-staging-{uuid.uuid4().hex}"
    try:
        buffers = [
            EpisodeBuffer(
                id=i, seed=ep.seed, observations=ep.observations,
                actions=ep.actions.astype(np.float32), rewards=ep.rewards,
                terminations=_last(len(ep), ep.terminated),
                truncations=_last(len(ep), ep.truncated),
            )
            for i, ep in enumerate(episodes)
        ]
        with minari_root_env(staging), warnings.catch_warnings():
            # Minari nags about code_permalink / author_email / eval_env
            warnings.simplefilter("ignore", UserWarning)
            ds = minari.create_dataset_from_buffers(
                dataset_id, buffers, env=env_id, algorithm_name=algorithm_name,
                author="torchrl_defog", ref_min_score=ref_min_score,
                ref_max_score=ref_max_score, description=description, data_format="hdf5",
            )
            if metadata:
                ds.storage.update_metadata({"defog": metadata})
        # namespace metadata files Minari expects next to the datasets
        for ns_file in staging.rglob("namespace_metadata.json"):
            dest = root / ns_file.relative_to(staging)
            if not dest.exists():
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(ns_file, dest)
        final.parent.mkdir(parents=True, exist_ok=True)
        _move_into_place(staging / dataset_id, final, overwrite=overwrite)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return final


def _move_into_place(built: Path, final: Path, *, overwrite: bool) -> None:
    """Rename the finished dataset ``built`` onto ``final``. A dataset that another writer put at
    ``final`` meanwhile is never silently replaced without ``overwrite``; with two writers racing
    on the last rename, the later one fails (``FileExistsError``) and the other's dataset stays."""
    old = None
    if final.exists():
        if not overwrite:
            raise FileExistsError(
                f"a dataset appeared at {final} while this one was being written (another writer?): "
                "kept it and dropped this one; pass overwrite=True (CLI: --overwrite) to replace it"
            )
        old = final.parent / f".defog-old-{uuid.uuid4().hex}"
        os.replace(final, old)
    try:
        os.rename(built, final)  # refuses a non-empty directory that another writer put there
    except OSError as err:
        if old is not None and not final.exists():
            os.replace(old, final)  # put the previous dataset back
            old = None
        if err.errno in (errno.EEXIST, errno.ENOTEMPTY):
            raise FileExistsError(
                f"another writer put a dataset at {final} while this one was being written: kept "
                "theirs and dropped this one"
            ) from None
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _last(n: int, flag: bool) -> np.ndarray:
    out = np.zeros(n, bool)
    out[-1] = flag
    return out


def collect_dataset(
    env: str = "hopper",
    level: str = "medium",
    *,
    episodes: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    size: str = "default",
    overwrite: bool = False,
    progress: bool = False,
    n_envs: int = 16,
    policy_path: str | os.PathLike | None = None,
) -> CollectResult:
    """Roll out the behaviour policy of ``level`` and write ``defog/<env>/<level>-v0``.

    Args:
        env: ``hopper``, ``halfcheetah`` or ``walker2d`` (or their gymnasium ids).
        level: one of ``expert``, ``medium``, ``medium-replay``, ``random``.
        episodes / steps: dataset size (at most one; ``steps`` is exact, the last episode is cut
            and marked truncated). Default: ``DEFAULT_STEPS``; medium-replay: the trainer's
            history (as many episodes as it rolled out), subsampled evenly over the training
            iterations to ``MEDIUM_REPLAY_MAX_STEPS`` when longer.
        seed: everything is a deterministic function of it.
        out: root directory of the Minari datasets (default ``$MINARI_DATASETS_PATH``).
        size: ``"default"`` or ``"tiny"`` (a few hundred steps, for tests).
        overwrite: replace an existing dataset of the same id.
        progress: show a tqdm bar.
        n_envs: envs stepped side by side (speed only; the data do not depend on it).
        policy_path: a policy file other than the shipped one.
    """
    entry = env_entry(env)
    check_level(level)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"`seed` must be a non-negative integer, got {seed!r}")
    record = None if level == "random" else load_policy_record(entry.name, policy_path)
    planned, n_seeds, max_steps = _plan(level, record, episodes, steps, size)
    probe = make_env(entry.env_id)
    behaviour = _Behaviour(level, record, probe.action_space, int(seed), planned)
    seeds = _Seeds((int(seed), _LEVEL_CODE[level]), n_seeds)
    dsid = dataset_id_for(entry.name, level)
    with dataset_lock(datasets_root(out), dsid):  # one writer per dataset id; the other fails
        if (datasets_root(out) / dsid).exists() and not overwrite:
            raise FileExistsError(
                f"a dataset already exists at {datasets_root(out) / dsid}; pass overwrite=True "
                "(CLI: --overwrite)"
            )
        bar = update = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=max_steps, unit="step", desc=dsid)

            def update_bar(n):
                # episodes still running past `steps` are cut afterwards: keep the bar at the cap
                bar.update(n if max_steps is None else max(0, min(n, max_steps - bar.n)))

            update = update_bar
        t0 = time.perf_counter()
        try:
            stats = run_episodes(
                entry.env_id, behaviour, seeds, n_envs=n_envs, record=True, max_steps=max_steps,
                progress=update,
            )
        finally:
            if bar is not None:
                bar.close()
        eps = stats.episodes
        returns = np.array([ep.total_return for ep in eps])
        # returns of episodes cut by `steps` are partial: score complete episodes when there are any
        full = np.array([not (ep.truncated and len(ep) < _limit(probe)) for ep in eps])
        mean_return = float(returns[full].mean() if full.any() else returns.mean())
        meta = {
            "env": entry.name, "env_id": entry.env_id, "level": level, "seed": int(seed),
            "algorithm": "ARS V2-t behaviour policy" if level != "random" else "uniform random",
            "action_noise": ACTION_NOISE if level in ("expert", "medium") else 0.0,
            "ref_min_score": entry.ref_min_score, "ref_max_score": entry.ref_max_score,
            "mean_return": mean_return, "normalized_score": normalized_score(entry.name, mean_return),
            "generator": "torchrl_defog.datasets.generate",
        }
        if record is not None:
            meta["policy"] = {k: record.meta[k] for k in ("command", "expert_return", "medium_return")}
        path = write_minari_dataset(
            dsid, eps, entry.env_id, root=out, metadata=meta, overwrite=overwrite,
            ref_min_score=entry.ref_min_score, ref_max_score=entry.ref_max_score,
            algorithm_name=meta["algorithm"],
            description=f"D4RL-like {level} dataset for {entry.env_id} made by torchrl_defog "
            f"(seed {seed}).",
        )
        sec = time.perf_counter() - t0
    return CollectResult(
        dsid, path, entry.name, level, int(seed), len(eps), int(sum(len(e) for e in eps)),
        mean_return, normalized_score(entry.name, mean_return), sec,
    )


def _limit(env) -> int:
    return (env.spec.max_episode_steps if env.spec is not None else None) or 1000


def generate_dataset(
    env: str = "hopper",
    level: str = "medium",
    *,
    episodes: int | None = None,
    steps: int | None = None,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    **kwargs,
) -> Path:
    """Generate ``defog/<env>/<level>-v0`` and return its directory (see ``collect_dataset``).

    Examples:
        >>> import tempfile
        >>> from torchrl_defog.data.minari import load_dataset
        >>> root = tempfile.mkdtemp()
        >>> path = generate_dataset("hopper", "random", steps=50, out=root)
        >>> load_dataset(path)["action"].shape
        torch.Size([50, 3])
    """
    return collect_dataset(
        env, level, episodes=episodes, steps=steps, seed=seed, out=out, **kwargs
    ).path
