"""Atari pixel datasets from scripted RAM / emulator controllers, written as Minari datasets.

The DQN-Replay datasets cannot be downloaded here; these are made on CPU instead
(see :mod:`torchrl_defog.datasets.atari_policies` for the controllers). Levels:

- ``expert``: the controller with epsilon-random actions, ``epsilon = 0.01``;
- ``medium``: ``epsilon = 0.3``;
- ``mixed``: episode ``j`` of ``E`` uses ``epsilon = j / (E - 1)`` (from the controller to
  uniform random, a replay-like mixture of skill levels).

Env: ``ALE/<Game>-v5`` (grayscale, frameskip 4, sticky actions 0.25, minimal action set),
episodes capped at ``max_episode_steps`` (truncated there). Raw game scores are the rewards.

Storage (Minari hdf5, **raw uint8, no JPEG**): each step stores its newest preprocessed frame
(``Box(0, 255, (84, 84), uint8)``, from :func:`~torchrl_defog.envs.atari.preprocess_frame`) and
the action as a one-hot ``Box(0, 1, (n_actions,), float32)`` (TorchRL's one-hot convention, so
the generic :func:`~torchrl_defog.data.minari.load_dataset` reads these datasets too, as float
frames). :func:`load_atari_dataset` stacks the last 4 frames per step (the first frame repeated
at an episode start, like ``CatFrames(padding="same")`` at reset) and keeps ``uint8``: its
observations equal the env's (:func:`~torchrl_defog.envs.atari.make_atari_env`) byte for byte.
"""
from __future__ import annotations

import os
import shutil
import time
import warnings

import numpy as np
import torch
from tensordict import TensorDict

from ..data.minari import dataset_info, datasets_root, minari_root_env, resolve_dataset_path
from ..envs.atari import FRAME_STACK, atari_game, preprocess_frame
from .atari_policies import make_behaviour_policy
from .generate import CollectResult
from .registry import ATARI_LEVELS, normalized_score

__all__ = [
    "ATARI_LEVELS",
    "ATARI_EPSILON",
    "collect_atari_dataset",
    "load_atari_dataset",
    "stack_frames",
]


ATARI_EPSILON = {"expert": 0.01, "medium": 0.3}
DEFAULT_EPISODES = 10
DEFAULT_MAX_EPISODE_STEPS = 2000


def _epsilon(level: str, j: int, n: int) -> float:
    if level == "mixed":
        return j / max(n - 1, 1)
    return ATARI_EPSILON[level]


def _run_episode(env, policy, eps: float, seed: int, rng, max_steps: int):
    obs, _ = env.reset(seed=int(seed))
    ale = env.unwrapped.ale
    policy.reset()
    frames, actions, rewards = [preprocess_frame(torch.from_numpy(obs)).numpy()], [], []
    terminated = truncated = False
    n_actions = env.action_space.n
    while not (terminated or truncated):
        a = policy(ale)  # always called, so a stateful controller sees every step
        if rng.random() < eps:
            a = int(rng.integers(n_actions))
        obs, r, terminated, truncated, _ = env.step(a)
        frames.append(preprocess_frame(torch.from_numpy(obs)).numpy())
        actions.append(a)
        rewards.append(float(r))
        if len(actions) >= max_steps:
            truncated = True
    return np.stack(frames), np.asarray(actions, np.int64), np.asarray(rewards, np.float64), terminated, truncated


def collect_atari_dataset(
    env: str = "breakout",
    level: str = "expert",
    *,
    episodes: int | None = None,
    seed: int = 0,
    out: str | os.PathLike | None = None,
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
    overwrite: bool = False,
    progress: bool = False,
) -> CollectResult:
    """Roll out the scripted controller of ``env`` at ``level``; write ``defog/<env>/<level>-v0``.

    Args:
        env: ``breakout``, ``qbert`` or ``seaquest`` (or the ALE id).
        level: ``expert``, ``medium`` or ``mixed``.
        episodes: number of episodes (default 10).
        seed: episode ``j`` is reset with ``seed * 100_003 + j``; epsilon draws come from
            ``numpy.random.default_rng((seed, j))``.
        out: Minari datasets root (default ``$MINARI_DATASETS_PATH``).
        max_episode_steps: episode cap (agent steps, 4 frames each).

    Examples:
        >>> import tempfile
        >>> r = collect_atari_dataset("breakout", "expert", episodes=1, max_episode_steps=30,
        ...                           out=tempfile.mkdtemp())
        >>> load_atari_dataset(r.path)["observation"].shape
        torch.Size([30, 4, 84, 84])
    """
    game = atari_game(env)
    if level not in ATARI_LEVELS:
        raise ValueError(f"unknown Atari level {level!r}; expected one of {list(ATARI_LEVELS)}")
    n = DEFAULT_EPISODES if episodes is None else int(episodes)
    if n < 1 or int(max_episode_steps) < 1:
        raise ValueError(f"episodes and max_episode_steps must be >= 1, got {n}, {max_episode_steps}")
    dsid = f"defog/{game.name}/{level}-v0"
    root = datasets_root(out)
    final = root / dsid
    from ..lock import dataset_lock

    with dataset_lock(root, dsid):  # one writer per dataset id; a second one fails clearly
        return _collect_atari_locked(game, level, n, seed, root, final, dsid, max_episode_steps, overwrite, progress)


def _collect_atari_locked(game, level, n, seed, root, final, dsid, max_episode_steps, overwrite, progress):
    import ale_py
    import gymnasium as gym
    import minari
    from minari.data_collector import EpisodeBuffer

    if final.exists() and not overwrite:
        raise FileExistsError(f"a dataset already exists at {final}; pass overwrite=True (CLI: --overwrite)")
    gym.register_envs(ale_py)
    genv = gym.make(game.env_id, obs_type="grayscale", frameskip=4, repeat_action_probability=0.25)
    n_actions = int(genv.action_space.n)
    t0 = time.perf_counter()
    buffers, returns = [], []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n, unit="ep", desc=dsid)
    eye = np.eye(n_actions, dtype=np.float32)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the per-frame resize is tiny: threads only add overhead
    try:
        for j in range(n):
            rng = np.random.default_rng((int(seed), j))
            policy = make_behaviour_policy(game.name, n_actions, rng)
            ep_seed = int(seed) * 100_003 + j
            frames, acts, rews, term, trunc = _run_episode(
                genv, policy, _epsilon(level, j, n), ep_seed, rng, int(max_episode_steps)
            )
            last = np.arange(len(acts)) == len(acts) - 1
            buffers.append(EpisodeBuffer(
                id=j, seed=ep_seed, observations=frames, actions=eye[acts], rewards=rews,
                terminations=last & term, truncations=last & trunc,
            ))
            returns.append(float(rews.sum()))
            if bar is not None:
                bar.update(1)
    finally:
        torch.set_num_threads(threads)
    genv.close()
    if bar is not None:
        bar.close()
    meta = {
        "env": game.name, "env_id": game.env_id, "level": level, "seed": int(seed),
        "algorithm": f"scripted {type(policy).__name__} + epsilon-random",
        "epsilon": "j/(E-1) per episode" if level == "mixed" else ATARI_EPSILON[level],
        "frame": "84x84 grayscale uint8 (area resize), newest frame per step; stack 4 at load",
        "max_episode_steps": int(max_episode_steps), "mean_return": float(np.mean(returns)),
        "ref_min_score": game.ref_min_score, "ref_max_score": game.ref_max_score,
        "generator": "torchrl_defog.datasets.atari",
    }
    if final.exists():
        shutil.rmtree(final)
    root.mkdir(parents=True, exist_ok=True)
    from gymnasium import spaces

    with minari_root_env(root), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        ds = minari.create_dataset_from_buffers(
            dsid, buffers, env=game.env_id, algorithm_name=meta["algorithm"], author="torchrl_defog",
            observation_space=spaces.Box(0, 255, (84, 84), np.uint8),
            action_space=spaces.Box(0.0, 1.0, (n_actions,), np.float32),
            ref_min_score=game.ref_min_score, ref_max_score=game.ref_max_score,
            description=f"Scripted-controller {level} pixel dataset for {game.env_id} (torchrl_defog).",
            data_format="hdf5", jpeg_encoding=False,
        )
        ds.storage.update_metadata({"defog": meta})
    mean = float(np.mean(returns))
    return CollectResult(
        dsid, final, game.name, level, int(seed), n, int(sum(len(b.rewards) for b in buffers)),
        mean, normalized_score(game.name, mean), time.perf_counter() - t0,
    )


def stack_frames(frames: torch.Tensor, n: int = FRAME_STACK) -> torch.Tensor:
    """``[T, H, W]`` frames of one episode -> ``[T, n, H, W]`` (oldest first, first frame repeated).

    Examples:
        >>> import torch
        >>> stack_frames(torch.arange(3).view(3, 1, 1), 2).flatten(1).tolist()
        [[0, 0], [0, 1], [1, 2]]
    """
    t = torch.arange(frames.shape[0]).unsqueeze(-1) + torch.arange(-n + 1, 1)
    return frames[t.clamp_min(0)]


def load_atari_dataset(
    dataset_id_or_path, *, root=None, frame_stack: int = FRAME_STACK
) -> TensorDict:
    """Load an Atari pixel dataset as a flat TED TensorDict with ``uint8`` frame stacks.

    Layout as :func:`~torchrl_defog.data.minari.load_dataset` except: ``"observation"`` is
    ``uint8 [N, frame_stack, 84, 84]``; ``"action"`` is one-hot ``float32 [N, n_actions]``;
    ``("next", "observation")`` is not stored (DT training does not read it; it would double
    the memory).
    """
    import minari

    data = resolve_dataset_path(dataset_id_or_path, root=root)
    info = dataset_info(data)
    ds = minari.MinariDataset(data)
    cols = {k: [] for k in ("obs", "act", "rew", "term", "trunc", "ep", "t", "rtg")}
    for e, ep in enumerate(ds.iterate_episodes()):
        frames = torch.from_numpy(np.asarray(ep.observations))
        if frames.dtype != torch.uint8 or frames.ndim != 3:
            raise ValueError(
                f"dataset {info.dataset_id!r}: episode {ep.id} observations must be uint8 "
                f"[T+1, H, W] frames, got {frames.dtype} {tuple(frames.shape)}"
            )
        r = np.asarray(ep.rewards, np.float64).reshape(-1)
        n = len(r)
        te = np.asarray(ep.terminations, bool).reshape(-1).copy()
        tr = np.asarray(ep.truncations, bool).reshape(-1).copy()
        if not (te[-1] or tr[-1]):
            tr[-1] = True
        cols["obs"].append(stack_frames(frames, frame_stack)[:n])
        cols["act"].append(torch.as_tensor(np.asarray(ep.actions), dtype=torch.float32))
        cols["rew"].append(r)
        cols["term"].append(te)
        cols["trunc"].append(tr)
        cols["ep"].append(np.full(n, e, np.int64))
        cols["t"].append(np.arange(n, dtype=np.int64))
        cols["rtg"].append(np.cumsum(r[::-1])[::-1])
    if not cols["obs"]:
        raise ValueError(f"dataset {info.dataset_id!r} holds no episodes")

    def col(xs, dtype):
        return torch.from_numpy(np.concatenate(xs)).to(dtype).unsqueeze(-1)

    timestep = col(cols["t"], torch.int64)
    term, trunc = col(cols["term"], torch.bool), col(cols["trunc"], torch.bool)
    return TensorDict(
        {
            "observation": torch.cat(cols["obs"]),
            "action": torch.cat(cols["act"]),
            "episode": torch.from_numpy(np.concatenate(cols["ep"])),
            "timestep": timestep,
            "is_init": timestep == 0,
            "return_to_go": col(cols["rtg"], torch.float32),
            "next": {
                "reward": col(cols["rew"], torch.float32),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
            },
        },
        batch_size=[timestep.shape[0]],
    )
