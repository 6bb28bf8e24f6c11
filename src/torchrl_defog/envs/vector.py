"""ShardedVectorEnv: a gymnasium vector env whose sub-envs are stepped in several processes.

Gymnasium's ``AsyncVectorEnv`` runs one process per sub-env (a drop-rate sweep has 100 of
them); ``SyncVectorEnv`` steps them all in one. This one splits the sub-envs into ``workers``
contiguous shards: the calling process steps shard 0 itself while worker processes step the
others, so a batched policy in the main process sees one ``[N]`` batch and each sub-env is
stepped exactly as ``SyncVectorEnv`` with ``AutoresetMode.DISABLED`` would step it (same
seeds, same reset / step calls): results do not depend on ``workers``.

Sub-envs can be switched off with :meth:`set_active`: an inactive sub-env is not stepped (its
observation stays, reward 0, not done). The drop-rate sweep switches off the episodes it has
finished counting, so episodes that end early (falls at high drop rates) stop costing time.
"""
from __future__ import annotations

import multiprocessing as mp
import time
from typing import List, Optional, Sequence

import gymnasium as gym
import numpy as np

__all__ = ["ShardedVectorEnv"]

_TIMEOUT_S = 300.0  # a worker that does not answer a step / reset in this long is reported lost


class _Shard:
    """A few gymnasium envs stepped one by one (the body of a worker)."""

    def __init__(self, env_id: str, seeds: Sequence[int]):
        self.envs = [gym.make(env_id) for _ in seeds]
        self.obs = [env.reset(seed=int(s))[0] for env, s in zip(self.envs, seeds)]

    def reset(self, mask: Optional[np.ndarray]):
        for i, env in enumerate(self.envs):
            if mask is None or mask[i]:
                self.obs[i] = env.reset()[0]
        return np.stack(self.obs)

    def step(self, actions: np.ndarray, active: np.ndarray):
        n = len(self.envs)
        rew = np.zeros(n, dtype=np.float64)
        term = np.zeros(n, dtype=np.bool_)
        trunc = np.zeros(n, dtype=np.bool_)
        for i, env in enumerate(self.envs):
            if active[i]:
                self.obs[i], rew[i], term[i], trunc[i], _ = env.step(actions[i])
        return np.stack(self.obs), rew, term, trunc

    def close(self):
        for env in self.envs:
            env.close()


def _worker(conn, env_id: str, seeds: List[int]) -> None:
    shard = None
    try:
        shard = _Shard(env_id, seeds)
        conn.send(("ok", (shard.envs[0].observation_space, shard.envs[0].action_space)))
        while True:
            cmd, payload = conn.recv()
            if cmd == "step":
                conn.send(("ok", shard.step(*payload)))
            elif cmd == "reset":
                conn.send(("ok", shard.reset(payload)))
            elif cmd == "close":
                break
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception as err:  # noqa: BLE001 - reported to the parent, which raises
        try:
            conn.send(("error", f"{type(err).__name__}: {err}"))
        except OSError:
            pass
    finally:
        if shard is not None:
            shard.close()
        conn.close()


class ShardedVectorEnv(gym.vector.VectorEnv):
    """``len(seeds)`` copies of ``env_id`` in ``workers`` shards (the caller steps shard 0).

    Each sub-env ``i`` is reset once with ``seed=seeds[i]`` at construction; later resets
    continue its own RNG (``reset()`` without a seed), as ``SyncVectorEnv.reset(seed=seeds)``
    followed by partial resets does. ``autoreset_mode`` is ``DISABLED``: TorchRL's
    ``GymWrapper`` resets finished sub-envs through ``options={"reset_mask": mask}``.

    Args:
        env_id: a gymnasium id.
        seeds: one seed per sub-env.
        workers: number of shards (>= 1); 1 steps everything in the calling process.

    Examples:
        >>> import numpy as np
        >>> from torchrl_defog.envs.vector import ShardedVectorEnv
        >>> env = ShardedVectorEnv("Hopper-v5", seeds=[0, 1, 2], workers=2)
        >>> obs, _ = env.reset()
        >>> obs.shape
        (3, 11)
        >>> env.set_active(np.array([True, False, True]))
        >>> obs2, reward, term, trunc, _ = env.step(np.zeros((3, 3)))
        >>> bool((obs2[1] == obs[1]).all()), float(reward[1])
        (True, 0.0)
        >>> env.close()
    """

    def __init__(self, env_id: str, seeds: Sequence[int], workers: int = 1):
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise ValueError("ShardedVectorEnv needs at least one sub-env (seeds is empty)")
        workers = int(workers)
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers!r}")
        workers = min(workers, len(seeds))
        self.num_envs = len(seeds)
        bounds = np.linspace(0, self.num_envs, workers + 1).round().astype(int)
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        self._conns, self._procs = [], []
        self._closed = False
        ctx = mp.get_context("fork" if "fork" in mp.get_all_start_methods() else "spawn")
        try:
            # shard 0 first: the env's modules are imported (and their one-time probes run) here,
            # and forked workers inherit them instead of each importing them again
            self._local = _Shard(env_id, seeds[self._slices[0]])
            for sl in self._slices[1:]:
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_worker, args=(child, env_id, seeds[sl]), daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            for i in range(len(self._conns)):
                self._recv(i)  # spaces: the worker is up
        except BaseException:
            self.close()
            raise
        self.single_observation_space = self._local.envs[0].observation_space
        self.single_action_space = self._local.envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.metadata = dict(getattr(self._local.envs[0], "metadata", {}) or {})
        self.metadata["autoreset_mode"] = gym.vector.AutoresetMode.DISABLED
        self.render_mode = None
        self.spec = None
        self._active = np.ones(self.num_envs, dtype=np.bool_)

    @property
    def workers(self) -> int:
        return len(self._slices)

    @property
    def autoreset_mode(self):
        return gym.vector.AutoresetMode.DISABLED

    @property
    def envs(self):
        """The sub-envs stepped in this process (shard 0)."""
        return self._local.envs

    def set_active(self, active: np.ndarray) -> None:
        """Step only the sub-envs where ``active`` is True (the others keep their observation)."""
        active = np.asarray(active, dtype=np.bool_).reshape(-1)
        if active.shape != (self.num_envs,):
            raise ValueError(f"active must have shape ({self.num_envs},), got {active.shape}")
        self._active = active.copy()

    def _send(self, i: int, message) -> None:
        try:
            self._conns[i].send(message)
        except OSError:  # broken pipe: the worker is gone
            self._procs[i].join(timeout=1)
            raise RuntimeError(f"ShardedVectorEnv: worker {i + 1} died (exit code {self._procs[i].exitcode})") from None

    def _recv(self, i: int):
        conn = self._conns[i]
        deadline = time.monotonic() + _TIMEOUT_S
        while not conn.poll(0.5):
            if not self._procs[i].is_alive() or time.monotonic() > deadline:
                code = self._procs[i].exitcode
                raise RuntimeError(
                    f"ShardedVectorEnv: worker {i + 1} "
                    + (f"died (exit code {code})" if code is not None else f"did not answer in {_TIMEOUT_S:.0f} s")
                )
        status, payload = conn.recv()
        if status != "ok":
            raise RuntimeError(f"ShardedVectorEnv: worker {i + 1} failed: {payload}")
        return payload

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            raise ValueError(
                "ShardedVectorEnv is seeded once at construction (seeds=...); reset(seed=...) is not supported"
            )
        mask = None if not options or "reset_mask" not in options else np.asarray(options["reset_mask"], dtype=np.bool_)
        for i, sl in enumerate(self._slices[1:]):
            self._send(i, ("reset", None if mask is None else mask[sl]))
        parts = [self._local.reset(None if mask is None else mask[self._slices[0]])]
        parts += [self._recv(i) for i in range(len(self._conns))]
        return np.concatenate(parts), {}

    def step(self, actions):
        actions = np.asarray(actions)
        for i, sl in enumerate(self._slices[1:]):
            self._send(i, ("step", (actions[sl], self._active[sl])))
        sl0 = self._slices[0]
        parts = [self._local.step(actions[sl0], self._active[sl0])]
        parts += [self._recv(i) for i in range(len(self._conns))]
        obs, rew, term, trunc = (np.concatenate(x) for x in zip(*parts))
        return obs, rew, term, trunc, {}

    def close(self, **kwargs):
        if self._closed:
            return
        self._closed = True
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except OSError:
                pass
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        for conn in self._conns:
            conn.close()
        local = getattr(self, "_local", None)
        if local is not None:
            local.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001
            pass
