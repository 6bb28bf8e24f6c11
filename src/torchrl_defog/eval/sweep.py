"""Return versus test drop rate: the paper's evaluation (Figure 3), batched and unbiased.

All (drop condition, episode) pairs run as ONE batched TorchRL env (gymnasium's in-process
``SyncVectorEnv`` wrapped by TorchRL's ``GymWrapper``, autoreset disabled so TorchRL handles
partial resets), with :class:`~torchrl_defog.envs.FrameDropTransform` giving every sub-env its
own drop rate and its own drop stream. Unlike the authors' evaluation:

- every sub-env draws its own drops (the authors' parallel episodes drop together);
- streams are keyed by (seed, drop condition, episode), so they are not nested across rates and
  an episode's result does not depend on what else is in the batch;
- each episode is counted exactly once, to its own end (no ``break_when_any_done`` bias).

Episode ``e`` starts from the same initial state (env seed ``seed + e``) under every drop
condition, so curves compare like with like.

Normalised scores are ``100 * (R - ref_min_score) / (ref_max_score - ref_min_score)`` with the
:class:`ReferenceScores` the sweep is given (``defog eval``: the dataset's own, see
``eval_cmd.reference_scores``), by default the env's built-in ones (D4RL for MuJoCo, random /
human for Atari); the sweep records which (``ref_source``). Without reference returns they are NaN.
"""
from __future__ import annotations

import csv
import json
import math
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, List, Optional, Sequence, Union

import torch

from ..drop import DropProcess, as_drop_process

__all__ = ["evaluate_drop_rates", "DropRateSweep", "ReferenceScores", "make_eval_env", "condition_key"]

DEFAULT_DROP_RATES = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def condition_key(process: DropProcess) -> int:
    """A stable integer naming a drop condition (for drop-stream ids)."""
    return zlib.crc32(repr(process).encode()) & 0x7FFFFFFF


def _label(process: DropProcess) -> str:
    from ..drop import BernoulliDrop, RandomRateDrop

    if isinstance(process, BernoulliDrop):
        return f"{process.p:g}"
    if isinstance(process, RandomRateDrop) and process.window is None and process.burst_length is None:
        return f"U({process.low:g},{process.high:g})"
    return repr(process)


def _usable(lo, hi) -> bool:
    return (lo is not None and hi is not None and math.isfinite(lo) and math.isfinite(hi)
            and float(lo) != float(hi))


@dataclass(frozen=True)
class ReferenceScores:
    """The reference returns normalised scores are computed with, and where they come from.

    ``source`` is ``"dataset:<id>"`` (the dataset's ``ref_min_score`` / ``ref_max_score``),
    ``"builtin:<env>"`` (the env registry's) or ``"none"`` (no usable pair: normalised scores are
    NaN); ``note`` says why a dataset's own were not used.

    Examples:
        >>> ReferenceScores(0.0, 10.0, "dataset:mujoco/hopper/medium-v0").describe()
        "normalised with the reference returns of dataset 'mujoco/hopper/medium-v0'
        (ref_min_score 0, ref_max_score 10)"
        >>> ReferenceScores.builtin("hopper", None, None).source
        'none'
    """

    ref_min_score: Optional[float]
    ref_max_score: Optional[float]
    source: str
    note: str = ""

    @classmethod
    def builtin(cls, env: str, ref_min_score, ref_max_score, note: str = "") -> "ReferenceScores":
        """The env's built-in pair, or ``source="none"`` when it has no usable one."""
        if _usable(ref_min_score, ref_max_score):
            return cls(float(ref_min_score), float(ref_max_score), f"builtin:{env}", note)
        return cls(None, None, "none", note or f"env {env!r} has no built-in reference returns")

    def describe(self) -> str:
        """One line: which reference returns, and why."""
        why = f": {self.note}" if self.note else ""
        if self.source == "none":
            return f"no reference returns{f' ({self.note})' if self.note else ''}: normalised scores are NaN"
        kind, _, name = self.source.partition(":")
        what = f"dataset {name!r}" if kind == "dataset" else name
        return (f"normalised with the {'built-in ' if kind == 'builtin' else ''}reference returns of {what} "
                f"(ref_min_score {self.ref_min_score:g}, ref_max_score {self.ref_max_score:g}){why}")


@dataclass
class DropRateSweep:
    """Per-episode results of a sweep, with summaries per drop condition."""

    env: str
    agent: str
    seed: int
    target_return: float
    episodes: List[dict] = field(default_factory=list)
    ref_min_score: Optional[float] = None
    ref_max_score: Optional[float] = None
    #: where the reference returns come from (:class:`ReferenceScores`; None in older JSON files)
    ref_source: Optional[str] = None
    #: the agent's train-time drop processes (``Agent.train_process``; None when unknown)
    train_process: Optional[dict] = None
    #: the transform that filled the lost frames (its repr, e.g. a ``PredictedFrameTransform``);
    #: None: a lost frame is the held one
    fill: Optional[str] = None
    #: condition -> the drop process the sweep's env applied, read back from its
    #: ``FrameDropTransform`` (plain data, :func:`~torchrl_defog.drop.drop_process_to_state`; None in
    #: older JSON files)
    drop_processes: Optional[dict] = None

    def normalise(self, ret: float) -> float:
        """The normalised score of return ``ret`` (NaN without usable reference returns)."""
        if not _usable(self.ref_min_score, self.ref_max_score):
            return math.nan
        return 100.0 * (ret - self.ref_min_score) / (self.ref_max_score - self.ref_min_score)

    def summary(self) -> List[dict]:
        rows = []
        conditions = []
        for ep in self.episodes:
            if ep["condition"] not in conditions:
                conditions.append(ep["condition"])
        for cond in conditions:
            eps = [e for e in self.episodes if e["condition"] == cond]
            rets = torch.tensor([e["return"] for e in eps], dtype=torch.float64)
            n = rets.numel()
            std = float(rets.std(unbiased=True)) if n > 1 else 0.0
            mean = float(rets.mean())
            rows.append({
                "agent": self.agent,
                "env": self.env,
                "condition": cond,
                "drop_rate": eps[0]["drop_rate"],
                "episodes": n,
                "return_mean": mean,
                "return_std": std,
                "return_sem": std / math.sqrt(n) if n > 1 else 0.0,
                "normalized_mean": self.normalise(mean),
                "normalized_sem": (100.0 * std / math.sqrt(n) / (self.ref_max_score - self.ref_min_score))
                if (n > 1 and _usable(self.ref_min_score, self.ref_max_score)) else math.nan,
                "length_mean": float(sum(e["length"] for e in eps) / n),
            })
        return rows

    # -- output ---------------------------------------------------------------------------
    def to_json(self, path: Union[str, Path]) -> Path:
        """Write the sweep atomically (temp file, fsync, rename): a killed writer leaves either
        the previous file or none, never half a sweep."""
        from ..io import atomic_write_text

        return atomic_write_text(path, json.dumps({**asdict(self), "summary": self.summary()}, indent=2))

    def to_csv(self, path: Union[str, Path]) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = self.summary()
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
        return path

    @classmethod
    def from_json(cls, path: Union[str, Path]) -> "DropRateSweep":
        d = json.loads(Path(path).read_text())
        d.pop("summary", None)
        return cls(**d)


def make_eval_env(
    env_id: str,
    env_seeds: Sequence[int],
    *,
    processes: Sequence[DropProcess],
    stream_ids: Sequence[int],
    target_return: float,
    seed: int,
    max_steps: int = 1000,
    hold_keys=("observation", "return_to_go"),
    env_factory: Optional[Callable] = None,
    workers: int = 1,
    fill_transform: Optional[Callable] = None,
):
    """The evaluation pipeline: N gymnasium envs (one per episode) as one TorchRL batched env.

    ``GymWrapper(ShardedVectorEnv)`` -> ``DoubleToFloat`` -> ``StepCounter`` -> ``InitTracker`` ->
    ``TargetReturn(target, mode="reduce")`` -> ``FrameDropTransform`` (holds observation and
    return-to-go; one rate and one stream per sub-env).

    The gymnasium envs are stepped in ``workers`` processes
    (:class:`~torchrl_defog.envs.vector.ShardedVectorEnv`; each sub-env is stepped as
    ``SyncVectorEnv`` steps it, so results do not depend on ``workers``).
    ``env_factory(env_seeds)``, if given, builds the batched base env instead (e.g.
    :func:`~torchrl_defog.envs.atari.make_atari_env`'s preprocessed ALE). ``fill_transform()``,
    if given, builds a transform placed right after the ``FrameDropTransform`` that fills the
    lost frames (e.g. a :class:`~torchrl_defog.envs.PredictedFrameTransform`).
    """
    from torchrl.envs import Compose, DoubleToFloat, InitTracker, StepCounter, TargetReturn, TransformedEnv
    from torchrl.envs.libs.gym import GymWrapper

    from ..envs import FrameDropTransform

    n = len(env_seeds)
    if not (len(processes) == len(stream_ids) == n):
        raise ValueError(
            f"env_seeds ({n}), processes ({len(processes)}) and stream_ids ({len(stream_ids)}) must have one entry per sub-env"
        )
    if env_factory is not None:
        base = env_factory([int(s) for s in env_seeds])
        _check_no_drop_process(base)
    else:
        from ..envs.vector import ShardedVectorEnv

        # Every sub-env is seeded once with its own episode seed; later partial resets continue
        # that sub-env's own RNG, so nothing depends on its position in the batch or its shard.
        base = GymWrapper(ShardedVectorEnv(env_id, [int(s) for s in env_seeds], workers=workers))
    return TransformedEnv(
        base,
        Compose(
            DoubleToFloat(),
            StepCounter(max_steps=max_steps),
            InitTracker(),
            TargetReturn(target_return, mode="reduce", out_keys=["return_to_go"]),
            FrameDropTransform(
                process=list(processes),  # one process per sub-env, any mix of kinds
                in_keys=list(hold_keys),
                stream_ids=torch.as_tensor(list(stream_ids), dtype=torch.int64),
                seed=seed,
            ),
            *([fill_transform()] if fill_transform is not None else []),
        ),
    )


def _check_no_drop_process(base) -> None:
    """Refuse a base env that already drops frames: the sweep applies each test process itself."""
    from ..envs._frame_drop_placement import _describe, drop_processes

    found = [_describe(t) for t in drop_processes(base)]
    if not found:
        try:
            keys = set(base.full_observation_spec.keys(True, True)) | set(base.full_state_spec.keys(True, True))
        except Exception:  # noqa: BLE001 - an env without specs yet: the transform checks at its first reset
            keys = set()
        found = [repr(k) for k in ("drop_span", "frame_dropped", "_frame_drop_counter") if k in keys][:1]
        found = [f"an env that already outputs {found[0]}"] if found else []
    if found:
        from ..envs.frame_drop import FrameDropPlacementError

        raise FrameDropPlacementError(
            f"evaluate_drop_rates: the env built by env_factory already drops frames ({', '.join(found)}); the "
            "sweep applies each test drop process itself (drop_rates=[...]), so that env would drop frames twice "
            "and report a test rate that is not the one applied: give an env_factory without a frame-drop transform"
        )


def _process_state(process) -> dict:
    from ..drop import drop_process_to_state

    state = drop_process_to_state(process)
    return state if state is not None else {"type": "custom", "repr": repr(process)}


def _applied_processes(env) -> list:
    """The drop process of each sub-env, read back from the (one) frame-drop transform of ``env``."""
    from ..envs._frame_drop_placement import drop_processes

    found = drop_processes(env)
    if len(found) != 1:
        raise RuntimeError(f"the evaluation env has {len(found)} frame-drop transforms, expected exactly one")
    return list(found[0].processes)


@torch.no_grad()
def evaluate_drop_rates(
    policy: Callable,
    env: str = "hopper",
    *,
    drop_rates: Sequence[Union[float, DropProcess]] = DEFAULT_DROP_RATES,
    episodes: int = 10,
    seed: int = 0,
    target_return: float = 4000.0,
    max_steps: int = 1000,
    agent: str = "agent",
    progress: bool = True,
    chunk_size: Optional[int] = None,
    env_factory: Optional[Callable] = None,
    workers: Optional[int] = None,
    device=None,
    reference: Optional[ReferenceScores] = None,
    exploration_type="deterministic",
    fill_transform: Optional[Callable] = None,
) -> DropRateSweep:
    """Evaluate ``policy`` at every test drop rate, ``episodes`` episodes each.

    Args:
        policy: a TensorDict module mapping the env's TensorDict to one with ``"action"``,
            typically :class:`~torchrl_defog.modules.DeFogInferenceWrapper` (it keeps the
            per-sub-env context and resets it where ``"is_init"`` is set). Called in eval mode.
        env: short name (``hopper``, ``halfcheetah``, ``walker2d``) or a gymnasium id.
        drop_rates: Bernoulli test rates, or drop processes (e.g. ``MarkovDrop``).
        episodes: episodes per condition.
        seed: fixes env initial states (``seed + episode``) and drop streams.
        target_return: the return-to-go target (unscaled).
        max_steps: episode cap.
        chunk_size: at most this many sub-envs in one batched env (memory / latency); results
            do not depend on it.
        env_factory: ``env_seeds -> batched TorchRL env`` building the base env (see
            :func:`make_eval_env`); defaults to the preprocessed ALE pipeline for Atari games
            and to gymnasium envs otherwise. An env that already drops frames is refused
            (``FrameDropPlacementError``): the sweep applies each test process itself, and
            records it, read back from the env it ran, in ``drop_processes``.
        workers: processes stepping the gymnasium envs (``None``: :func:`default_workers`,
            as many as it measured faster with: 1 on a 2-core machine). Results are identical
            for every value.
        device: where the policy runs (default: the device of its parameters, CPU if it has
            none); each step copies the env's data there and the actions back, once.
        reference: the reference returns of the normalised scores (e.g. the dataset's; default:
            the env's built-in ones, :meth:`ReferenceScores.builtin`); recorded in the sweep.
        exploration_type: how a stochastic policy acts, as TorchRL's
            ``set_exploration_type`` takes it (``"deterministic"``, the default, as TorchRL's sota
            evaluations do: the distribution's deterministic action; ``"random"`` samples;
            ``None`` leaves each policy's own default interaction type).
        fill_transform: ``() -> Transform`` placed right after the ``FrameDropTransform`` of
            every evaluation env, to fill the lost frames, e.g.
            ``lambda: PredictedFrameTransform(model)``
            (:class:`~torchrl_defog.envs.PredictedFrameTransform`); recorded in the sweep's
            ``fill``. Default: a lost frame is the held one.

    Returns:
        a :class:`DropRateSweep` with raw and normalised returns (NaN without reference returns).

    Examples:
        >>> import torch
        >>> from torchrl_defog.eval import evaluate_drop_rates
        >>> def random_policy(td):
        ...     td["action"] = torch.zeros(*td.batch_size, 3)
        ...     return td
        >>> sweep = evaluate_drop_rates(random_policy, "hopper", drop_rates=[0.0, 0.5],
        ...                             episodes=2, max_steps=20, progress=False)
        >>> [row["episodes"] for row in sweep.summary()]
        [2, 2]
    """
    from ..families import family_for

    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes!r}")
    if not target_return > 0:
        raise ValueError(f"target_return must be positive, got {target_return!r}")
    family = family_for(env)
    spec = family.env_entry(env)
    if env_factory is None:
        env_factory = family.env_factory(env)
    processes = [p if isinstance(p, DropProcess) else as_drop_process(p) for p in drop_rates]
    jobs = [(ci, e) for ci in range(len(processes)) for e in range(int(episodes))]
    if reference is None:
        reference = ReferenceScores.builtin(spec.name, spec.ref_min_score, spec.ref_max_score)
    sweep = DropRateSweep(
        env=spec.name, agent=agent, seed=int(seed), target_return=float(target_return),
        ref_min_score=reference.ref_min_score, ref_max_score=reference.ref_max_score,
        ref_source=reference.source,
    )
    if fill_transform is not None:
        sweep.fill = repr(fill_transform())
    if hasattr(policy, "eval"):
        policy.eval()
    chunk = int(chunk_size or len(jobs))
    groups = [jobs[i:i + chunk] for i in range(0, len(jobs), chunk)]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(jobs), desc=f"eval {agent}", unit="ep", dynamic_ncols=True)
    if device is None:
        params = list(policy.parameters()) if hasattr(policy, "parameters") else []
        device = params[0].device if params else torch.device("cpu")
    device = torch.device(device)
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    results, applied = {}, {}
    with _exploration(exploration_type):
        for group in groups:
            group_results, group_applied = _run_group(
                policy, spec.env_id, group, processes, seed, target_return, max_steps, bar, env_factory,
                workers=workers, device=device, fill_transform=fill_transform,
            )
            results.update(group_results)
            applied.update({_label(processes[ci]): state for ci, state in group_applied.items()})
    if bar is not None:
        bar.close()
    for ci, e in jobs:
        ret, length = results[(ci, e)]
        proc = processes[ci]
        sweep.episodes.append({
            "condition": _label(proc),
            "drop_rate": float(proc.drop_rate),
            "episode": e,
            "return": ret,
            "length": length,
            "normalized": sweep.normalise(ret),
        })
    sweep.drop_processes = applied
    return sweep


def default_workers() -> int:
    """Processes the sweep steps its envs in by default: 1, the measured optimum on a 2-core
    machine (BENCHMARKS.md: with the policy batched over all episodes in the main process on 2
    torch threads, a second env process only competes with it: Hopper 13.4 s vs 13.5 s,
    HalfCheetah 13.0 s vs 14.5 s). Pass ``workers=N`` on machines with more cores."""
    return 1


def _exploration(exploration_type):
    """The ``set_exploration_type`` context of ``exploration_type`` (a name or an
    ``ExplorationType``; ``None``: no context)."""
    import contextlib

    from torchrl.envs.utils import ExplorationType, set_exploration_type

    if exploration_type is None:
        return contextlib.nullcontext()
    if isinstance(exploration_type, str):
        names = {e.name.lower(): e for e in ExplorationType}
        if exploration_type.lower() not in names:
            raise ValueError(f"exploration_type must be one of {sorted(names)} or None, got {exploration_type!r}")
        exploration_type = names[exploration_type.lower()]
    return set_exploration_type(exploration_type)


def _run_group(policy, env_id, group, processes, seed, target_return, max_steps, bar, env_factory=None,
               workers=1, device=None, fill_transform=None):
    env = make_eval_env(
        env_id,
        [seed + e for _, e in group],
        processes=[processes[ci] for ci, _ in group],
        stream_ids=[condition_key(processes[ci]) * 1_000_003 + e for ci, e in group],
        target_return=target_return,
        seed=seed,
        max_steps=max_steps,
        env_factory=env_factory,
        workers=workers,
        fill_transform=fill_transform,
    )
    vec = getattr(env.base_env, "_env", None)
    set_active = getattr(vec, "set_active", None)  # finished episodes stop being stepped
    on_host = device is None or device.type == "cpu"
    try:
        # the process each sub-env runs, read back from the env: the one the sweep reports
        applied = {}
        for (ci, _), process in zip(group, _applied_processes(env)):
            state, wanted = _process_state(process), _process_state(processes[ci])
            if state != wanted:
                raise RuntimeError(f"the evaluation env applies {state} where the sweep asked for {wanted}")
            applied[ci] = state
        n = len(group)
        returns = torch.zeros(n, dtype=torch.float64)
        lengths = torch.zeros(n, dtype=torch.int64)
        finished = torch.zeros(n, dtype=torch.bool)
        td = env.reset()
        if hasattr(policy, "reset"):
            policy.reset()
        for _ in range(max_steps):
            if on_host:
                td = policy(td)
            else:  # one copy to the policy's device and the actions back
                td.set("action", policy(td.to(device, non_blocking=True)).get("action").to("cpu"))
            td, td_next = env.step_and_maybe_reset(td)
            reward = td.get(("next", "reward")).reshape(n).double()
            done = td.get(("next", "done")).reshape(n)
            live = ~finished
            returns += torch.where(live, reward, torch.zeros_like(reward))
            lengths += live.long()
            newly = live & done
            finished |= done
            if bar is not None and bool(newly.any()):
                bar.update(int(newly.sum()))
            if bool(finished.all()):
                break
            if bool(newly.any()):
                if set_active is not None:
                    set_active((~finished).numpy())
                if hasattr(policy, "active"):  # DeFogInferenceWrapper: compute live episodes only
                    policy.active = ~finished
            td = td_next
        if bar is not None and not bool(finished.all()):
            bar.update(int((~finished).sum()))
    finally:
        if hasattr(policy, "active"):
            policy.active = None
        env.close()
    return {job: (float(returns[i]), int(lengths[i])) for i, job in enumerate(group)}, applied
