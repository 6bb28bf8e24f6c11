"""Rollout recording: the true MuJoCo state and the (held) observation the policy received, per frame.

No GL is needed here.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, List, Tuple

import numpy as np

__all__ = ["RolloutRecord", "ghost_state", "record_rollout"]


@dataclass
class RolloutRecord:
    """One recorded episode: per frame ``t = 0..T`` (frame 0 is the reset state).

    Attributes:
        env: short env name (``"halfcheetah"``); ``env_id``: its gymnasium id.
        drop: the drop condition (``repr`` of the drop process) and ``drop_rate`` its rate.
        true_qpos, true_qvel: the true MuJoCo state after step ``t``, ``[T + 1, nq]`` / ``[T + 1, nv]``.
        observation: the observation the policy received at frame ``t``, as written by the
            ``FrameDropTransform`` (held while frames are dropped), ``[T + 1, obs_dim]``.
        held_x: true x position (``qpos[0]``) at the last delivered frame, ``[T + 1]``.
        dropped: whether frame ``t`` was dropped; ``drop_span``: the transform's ``k_t``.
        reward: true reward of step ``t`` (0 for frame 0), ``[T + 1]``.
        done: whether the episode ended at the last frame; ``seed``, ``episode``: which episode.
    """

    env: str
    env_id: str
    drop: str
    drop_rate: float
    true_qpos: np.ndarray
    true_qvel: np.ndarray
    observation: np.ndarray
    held_x: np.ndarray
    dropped: np.ndarray
    drop_span: np.ndarray
    reward: np.ndarray
    done: bool = False
    seed: int = 0
    episode: int = 0
    dt: float = 0.05
    timing: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.true_qpos.shape[0])

    @property
    def steps(self) -> int:
        return len(self) - 1

    @property
    def returns(self) -> np.ndarray:
        """Return so far at each frame (true rewards), ``[T + 1]``."""
        return np.cumsum(self.reward)

    def ghost(self, t: int) -> Tuple[np.ndarray, np.ndarray]:
        """``(qpos, qvel)`` of the observed (ghost) body at frame ``t``."""
        return ghost_state(self.observation[t], self.held_x[t], self.true_qpos.shape[1])

    def last_delivered(self) -> np.ndarray:
        """Index of the last delivered frame at each frame, ``[T + 1]``."""
        return np.arange(len(self)) - self.drop_span

    def forward_since_delivered(self) -> np.ndarray:
        """How far (m) the true body moved forward since the last delivered frame, ``[T + 1]``."""
        return self.true_qpos[:, 0] - self.held_x

    def blind_summary(self) -> dict:
        """Forward progress since the last delivered frame at the end of the record (for the
        100% drop "blind" run: since frame 0) and the step at which the body was furthest
        forward (how long it kept moving forward)."""
        start = int(self.last_delivered()[-1])
        x = self.true_qpos[start:, 0]
        furthest = start + int(np.argmax(x))
        return {
            "blind_since": start,
            "blind_steps": self.steps - start,
            "forward_m": float(x[-1] - x[0]),
            "furthest_step": furthest,
            "furthest_m": float(x.max() - x[0]),
        }


def ghost_state(observation, held_x: float, nq: int) -> Tuple[np.ndarray, np.ndarray]:
    """``(qpos, qvel)`` of a locomotion body from its observation ``qpos[1:] ++ qvel`` and ``x``.

    Args:
        observation: the observation (``nq - 1 + nv`` values).
        held_x: the x position to place the body at (``qpos[0]``, absent from the observation).
        nq: the model's ``nq``.

    Examples:
        >>> import numpy as np
        >>> qpos, qvel = ghost_state(np.arange(5.0), 10.0, nq=3)
        >>> qpos.tolist(), qvel.tolist()
        ([10.0, 0.0, 1.0], [2.0, 3.0, 4.0])
    """
    obs = np.asarray(observation, dtype=np.float64).reshape(-1)
    if obs.shape[0] < nq - 1:
        raise ValueError(f"observation has {obs.shape[0]} values, expected at least nq - 1 = {nq - 1}")
    qpos = np.concatenate([[float(held_x)], obs[: nq - 1]])
    return qpos, obs[nq - 1:].copy()


def _check_layout(env_name: str, model, obs_dim: int) -> None:
    if obs_dim != model.nq - 1 + model.nv:
        raise ValueError(
            f"render: env {env_name!r} has observations of size {obs_dim}, not nq - 1 + nv = "
            f"{model.nq - 1 + model.nv} (qpos[1:] ++ qvel); only MuJoCo locomotion envs with that "
            "layout (hopper, halfcheetah, walker2d) can be drawn from their observations"
        )


@dataclass
class _Frame:
    qpos: np.ndarray
    qvel: np.ndarray
    obs: np.ndarray
    held_x: float
    dropped: bool
    span: int
    reward: float


def _frame(td, data, held_x, reward) -> _Frame:
    return _Frame(
        qpos=data.qpos.copy(), qvel=data.qvel.copy(),
        obs=td.get("observation").reshape(-1).double().numpy().copy(),
        held_x=held_x, dropped=bool(td.get("frame_dropped").reshape(())),
        span=int(td.get("drop_span").reshape(())), reward=reward,
    )


def record_rollout(
    policy: Callable,
    env: str = "halfcheetah",
    *,
    drop_rate: float = 0.9,
    process=None,
    steps: int = 200,
    seed: int = 0,
    episode: int = 0,
    target_return: float = 12000.0,
) -> RolloutRecord:
    """Run ``policy`` for one episode (at most ``steps`` steps) and record true and observed states.

    The env is the evaluation pipeline (:func:`~torchrl_defog.eval.make_eval_env`) with one
    sub-env, seeded and drop-streamed as episode ``episode`` of ``defog eval --seed seed``, so
    the video shows an episode of the evaluation. The record stops at the episode's end.

    Args:
        policy: TensorDict module mapping the env's TensorDict to one with ``"action"``
            (e.g. ``load_agent(path).inference``); ``reset()`` is called first if it has one.
        env: short name (``hopper``, ``halfcheetah``, ``walker2d``) or gymnasium id.
        drop_rate: Bernoulli drop rate (1.0: only the first frame is delivered).
        process: a :class:`~torchrl_defog.drop.DropProcess` instead of ``drop_rate``.
        steps: at most this many env steps (the record has ``steps + 1`` frames unless the
            episode ends earlier).

    Examples:
        >>> import torch
        >>> from torchrl_defog.eval.render import record_rollout
        >>> def still(td):
        ...     td["action"] = torch.zeros(*td.batch_size, 6)
        ...     return td
        >>> rec = record_rollout(still, "halfcheetah", drop_rate=0.5, steps=6)
        >>> len(rec), rec.observation.shape, bool(rec.dropped[0])
        (7, (7, 17), False)
    """
    import torch
    from torchrl.envs.utils import step_mdp

    from ...families import family_for
    from ...drop import as_drop_process
    from ..sweep import condition_key, make_eval_env

    spec = family_for(env).env_entry(env)
    steps = int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps!r}")
    proc = process if process is not None else as_drop_process(drop_rate)
    t0 = time.perf_counter()
    tenv = make_eval_env(
        spec.env_id, [int(seed) + int(episode)], processes=[proc],
        stream_ids=[condition_key(proc) * 1_000_003 + int(episode)],  # as evaluate_drop_rates
        target_return=float(target_return), seed=int(seed), max_steps=steps,
    )
    frames: List[_Frame] = []
    done = False
    try:
        mj = tenv.base_env._env.envs[0].unwrapped
        _check_layout(spec.name, mj.model, int(tenv.observation_spec["observation"].shape[-1]))
        if hasattr(policy, "eval"):
            policy.eval()
        if hasattr(policy, "reset"):
            policy.reset()
        with torch.no_grad():
            td = tenv.reset()
            held_x = float(mj.data.qpos[0])  # the reset frame is always delivered
            frames.append(_frame(td, mj.data, held_x, 0.0))
            for _ in range(steps):
                td = tenv.step(policy(td))
                nxt = td.get("next")
                if not bool(nxt.get("frame_dropped").reshape(())):
                    held_x = float(mj.data.qpos[0])  # delivered: the ghost moves to the true x
                frames.append(_frame(nxt, mj.data, held_x, float(nxt.get("reward").reshape(()))))
                if bool(nxt.get("done").reshape(())):
                    # ended by the env (not by reaching ``steps``, which truncates too)
                    done = bool(nxt.get("terminated").reshape(())) or len(frames) - 1 < steps
                    break
                td = step_mdp(td)
        dt = float(mj.dt)
    finally:
        tenv.close()
    return RolloutRecord(
        env=spec.name, env_id=spec.env_id, drop=repr(proc), drop_rate=float(proc.drop_rate),
        true_qpos=np.stack([f.qpos for f in frames]), true_qvel=np.stack([f.qvel for f in frames]),
        observation=np.stack([f.obs for f in frames]), held_x=np.array([f.held_x for f in frames]),
        dropped=np.array([f.dropped for f in frames]), drop_span=np.array([f.span for f in frames], dtype=np.int64),
        reward=np.array([f.reward for f in frames]), done=done, seed=int(seed), episode=int(episode), dt=dt,
        timing={"record_s": time.perf_counter() - t0},
    )
