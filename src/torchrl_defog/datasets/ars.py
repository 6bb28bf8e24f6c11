"""Augmented Random Search (ARS V2-t, Mania, Guy & Recht 2018) for the behaviour policies.

A linear policy ``a = clip(M (s - mu) / sigma)`` with running observation statistics ``(mu, sigma)``
over every state visited in training. Each iteration draws ``n_directions`` Gaussian perturbations
``delta_k``, rolls out ``M +/- noise * delta_k`` (one episode each, all in lock-step with one
batched matmul per step), keeps the ``top_directions`` best by ``max(r+, r-)`` and moves ``M`` by
``step_size / (b * sigma_R) * sum_k (r+_k - r-_k) delta_k``. Rewards are shifted by the survival
bonus on Hopper and Walker2d during training, as in the paper.

Optionally (``action_noise > 0``) every training and evaluation rollout adds Gaussian action noise
of that std, so that ARS maximises the return of the *noisy* policy the expert and medium datasets
are rolled out with (a policy on a knife edge, fine without noise, scores far less with it).

Long runs can write a checkpoint (``checkpoint=``, atomic, every ``checkpoint_every`` iterations and
on Ctrl-C) and resume from it; a resumed run is bit-identical to an uninterrupted one.

Rebuild the shipped policies (``datasets/policies/<env>.npz``) with::

    defog ars --env hopper
    defog ars --env halfcheetah
    defog ars --env walker2d
"""
from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .registry import ACTION_NOISE, env_entry, normalized_score
from .rollout import episode_seed, make_env, run_episodes

__all__ = ["ARSConfig", "ARS_PRESETS", "LinearPolicy", "train_ars", "main"]


@dataclass
class ARSConfig:
    """Hyper-parameters of one ARS run (defaults: the paper's Hopper values)."""

    env: str = "hopper"
    n_directions: int = 8  # N: perturbation directions per iteration
    top_directions: int = 4  # b: best directions used in the update
    step_size: float = 0.01  # alpha
    noise: float = 0.025  # nu: perturbation scale
    reward_shift: float = 1.0  # subtracted from every training reward (survival bonus)
    max_iterations: int = 180
    max_seconds: float | None = None  # optional wall-clock cap (makes the run timing-dependent)
    target_return: float | None = None  # stop once the evaluated return reaches it
    eval_every: int = 5
    eval_episodes: int = 3
    seed: int = 0
    n_envs: int = 16
    action_noise: float = 0.0  # Gaussian action-noise std in every training / eval rollout
    checkpoint_every: int = 10


# fields that may differ between a checkpoint and the run resuming it
_RESUMABLE = ("max_iterations", "max_seconds", "target_return", "checkpoint_every")


# The shipped policies' runs (max_iterations: where each was stopped). Hopper: the paper's V2-t
# values. Walker2d and HalfCheetah: N=16, b=8 (the paper's settings learnt too slowly or
# oscillated here); HalfCheetah also trains with the datasets' action noise, because a policy
# trained without it (5600 noise-free) lost 37% of its return under action noise 0.1.
ARS_PRESETS: dict[str, ARSConfig] = {
    "hopper": ARSConfig("hopper", 8, 4, 0.01, 0.025, 1.0, max_iterations=180),
    "halfcheetah": ARSConfig("halfcheetah", 16, 8, 0.02, 0.03, 0.0, max_iterations=642,
                             action_noise=0.1),
    "walker2d": ARSConfig("walker2d", 16, 8, 0.02, 0.03, 1.0, max_iterations=508),
}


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


def evaluate(env_id, policy: LinearPolicy, seeds, n_envs=8, envs=None, action_noise=0.0):
    """Undiscounted returns of ``policy`` (plus Gaussian action noise) for one episode per seed."""
    act = _with_action_noise(lambda o, j, t: policy(o), seeds, action_noise)
    return run_episodes(env_id, act, seeds, n_envs=n_envs, envs=envs).returns


def train_ars(cfg: ARSConfig, log=print, checkpoint: str | Path | None = None,
              resume: bool = False) -> dict:
    """Train; returns a record with every iteration's policy and the periodic evaluations.

    Ctrl-C (or SIGTERM under ``main``) ends training after the last complete iteration and
    still returns the record.

    Args:
        cfg: the run's hyper-parameters.
        log: called with one progress line per evaluation.
        checkpoint: if given, the full training state (policy, observation moments, RNG state,
            history) is written there atomically every ``cfg.checkpoint_every`` iterations and
            when training ends or is interrupted.
        resume: continue from ``checkpoint`` if it exists. Only ``max_iterations``,
            ``max_seconds``, ``target_return`` and ``checkpoint_every`` may differ from the
            checkpointed run; the continuation is identical to an uninterrupted run.
    """
    if not (cfg.action_noise >= 0.0 and np.isfinite(cfg.action_noise)):
        raise ValueError(f"ARSConfig.action_noise must be a finite std >= 0, got {cfg.action_noise!r}")
    if not 1 <= cfg.top_directions <= cfg.n_directions:
        raise ValueError(f"ARSConfig.top_directions must be in [1, n_directions={cfg.n_directions}], "
                         f"got {cfg.top_directions!r}")
    entry = env_entry(cfg.env)
    env_id = entry.env_id
    envs = [make_env(env_id) for _ in range(max(cfg.n_envs, 2 * cfg.n_directions))]
    obs_dim = envs[0].observation_space.shape[0]
    act_dim = envs[0].action_space.shape[0]
    rng = np.random.default_rng(cfg.seed)
    state = {"M": np.zeros((act_dim, obs_dim)), "moments": _RunningMoments(obs_dim),
             "timesteps": 0, "it": 0}
    hist = {k: [] for k in _HIST_KEYS}
    evals = {k: [] for k in _EVAL_KEYS}
    elapsed = 0.0
    if resume and checkpoint is not None and Path(checkpoint).is_file():
        elapsed = _load_checkpoint(Path(checkpoint), cfg, rng, state, hist, evals)
        log(f"[ars {cfg.env}] resumed from {checkpoint} at iteration {state['it']}")
    t0 = time.perf_counter() - elapsed

    def save():
        if checkpoint is not None:
            _save_checkpoint(Path(checkpoint), cfg, rng, state, hist, evals,
                             time.perf_counter() - t0)

    def evaluate_due() -> bool:
        """Run the periodic evaluation of the current iteration if due and not yet done."""
        it = state["it"]
        if it == 0 or it % cfg.eval_every or (evals["iteration"] and evals["iteration"][-1] == it):
            return False
        moments = state["moments"]
        pol = LinearPolicy(state["M"].copy(), moments.mean.copy(), moments.std.copy())
        seeds = [episode_seed(cfg.seed, 10**6 + it, e) for e in range(cfg.eval_episodes)]
        ret = float(evaluate(env_id, pol, seeds, envs=envs, action_noise=cfg.action_noise).mean())
        sec = time.perf_counter() - t0
        for k, v in zip(evals, (it, ret, state["timesteps"], sec)):
            evals[k].append(v)
        log(
            f"[ars {cfg.env}] it {it:4d}  steps {state['timesteps']:8d}  {sec:6.1f}s  "
            f"eval {ret:8.1f}  (normalised {normalized_score(cfg.env, ret):5.1f})"
        )
        return cfg.target_return is not None and ret >= cfg.target_return

    try:
        reached = evaluate_due()  # an evaluation interrupted before the checkpoint
        while not reached and state["it"] < cfg.max_iterations and (
            cfg.max_seconds is None or time.perf_counter() - t0 < cfg.max_seconds
        ):
            _iteration(cfg, env_id, envs, rng, state, hist, t0)
            reached = evaluate_due()
            if state["it"] % cfg.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        log(f"[ars {cfg.env}] interrupted: keeping {state['it']} complete iterations")
    save()
    moments = state["moments"]
    out = {k: list(v) for k, v in hist.items()}
    # the policy after the last update, so that hist[i] is the policy *used* in iteration i
    out["M"].append(state["M"].copy())
    out["mean"].append(moments.mean.copy())
    out["std"].append(moments.std.copy())
    return {
        "config": asdict(cfg),
        "history": {k: np.asarray(v) for k, v in out.items()},
        "evals": {k: np.asarray(v) for k, v in evals.items()},
    }


_HIST_KEYS = ("M", "mean", "std", "timesteps", "seconds", "train_return", "length")
_EVAL_KEYS = ("iteration", "return", "timesteps", "seconds")


def _save_checkpoint(path: Path, cfg, rng, state, hist, evals, elapsed: float) -> None:
    m = state["moments"]
    arrays = {f"hist_{k}": np.asarray(v) for k, v in hist.items()}
    arrays |= {f"evals_{k}": np.asarray(v) for k, v in evals.items()}
    info = {"config": asdict(cfg), "rng": rng.bit_generator.state, "it": state["it"],
            "timesteps": state["timesteps"], "moments_n": m.n, "elapsed": elapsed}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, M=state["M"], moments_sum=m.sum, moments_sumsq=m.sumsq,
                 info=np.array(json.dumps(info)), **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _load_checkpoint(path: Path, cfg, rng, state, hist, evals) -> float:
    with np.load(path) as z:
        info = json.loads(str(z["info"]))
        saved = {k: v for k, v in info["config"].items() if k not in _RESUMABLE}
        want = {k: v for k, v in asdict(cfg).items() if k not in _RESUMABLE}
        diff = {k: (saved.get(k), v) for k, v in want.items() if saved.get(k) != v}
        if diff:
            raise ValueError(
                f"ARS checkpoint {path} was written by another run; differing settings "
                f"(checkpoint, requested): {diff}. Only {list(_RESUMABLE)} may change on resume."
            )
        rng.bit_generator.state = info["rng"]
        state["M"] = z["M"].copy()
        m = state["moments"]
        m.n, m.sum, m.sumsq = int(info["moments_n"]), z["moments_sum"].copy(), z["moments_sumsq"].copy()
        state["it"], state["timesteps"] = int(info["it"]), int(info["timesteps"])
        for k in hist:
            v = z[f"hist_{k}"]
            hist[k] = [x.copy() for x in v] if k in ("M", "mean", "std") else v.tolist()
        for k in evals:
            evals[k] = z[f"evals_{k}"].tolist()
        return float(info["elapsed"])


def _iteration(cfg, env_id, envs, rng, state, hist, t0) -> None:
    """One ARS update; ``state``, ``hist`` and ``rng`` change only once the rollouts are complete."""
    rng_state = rng.bit_generator.state
    try:
        _iteration_body(cfg, env_id, envs, rng, state, hist, t0)
    except BaseException:
        rng.bit_generator.state = rng_state  # an interrupted iteration leaves no trace
        raise


def _iteration_body(cfg, env_id, envs, rng, state, hist, t0) -> None:
    M, moments = state["M"], state["moments"]
    n, b = cfg.n_directions, cfg.top_directions
    mean, std = moments.mean.copy(), moments.std.copy()
    deltas = rng.standard_normal((n,) + M.shape)
    # episode 2k uses M + nu delta_k, episode 2k + 1 uses M - nu delta_k
    signs = np.tile([1.0, -1.0], n)
    mats = M[None] + cfg.noise * signs[:, None, None] * np.repeat(deltas, 2, axis=0)

    seeds = [episode_seed(cfg.seed, state["it"], e) for e in range(2 * n)]

    def linear(o, j, t):
        return np.einsum("wao,wo->wa", mats[j], (o - mean) / std)

    policy = _with_action_noise(linear, seeds, cfg.action_noise)
    st = run_episodes(env_id, policy, seeds, n_envs=2 * n, envs=envs,
                      reward_shift=cfg.reward_shift)
    r = st.returns.reshape(n, 2)
    order = np.argsort(-r.max(axis=1))[:b]
    r_top = r[order]
    sigma_r = r_top.std()
    if sigma_r < 1e-8:
        sigma_r = 1.0
    step = cfg.step_size / (b * sigma_r) * np.einsum(
        "k,kao->ao", r_top[:, 0] - r_top[:, 1], deltas[order]
    )
    # commit
    hist["M"].append(M.copy())
    hist["mean"].append(mean)
    hist["std"].append(std)
    state["timesteps"] += st.steps
    hist["timesteps"].append(state["timesteps"])
    hist["seconds"].append(time.perf_counter() - t0)
    hist["train_return"].append(float((r + cfg.reward_shift * st.lengths.reshape(n, 2)).mean()))
    hist["length"].append(float(st.lengths.mean()))
    moments.add(st.obs_count, st.obs_sum, st.obs_sumsq)
    state["M"] = M + step
    state["it"] += 1


def _policy_at(record: dict, it: int) -> LinearPolicy:
    h = record["history"]
    return LinearPolicy(h["M"][it], h["mean"][it], h["std"][it])


def _medium_band(expert_ret, medium_ratio):
    """``(middle, half-width)`` of the central half of the medium range."""
    lo, hi = medium_ratio[0] * expert_ret, medium_ratio[1] * expert_ret
    return 0.5 * (lo + hi), 0.25 * (hi - lo)


def _pick_medium(candidates, score, expert_ret, medium_ratio, log):
    """Scan ``candidates`` earliest first; return ``(candidate, score(candidate))`` of the first one
    scoring in the central half of the medium range, else of the one closest to its middle."""
    mid, quarter = _medium_band(expert_ret, medium_ratio)
    best = None
    for c in candidates:
        it, ret = scored = score(c)
        log(f"  iteration {it}: return {ret:.1f} ({ret / expert_ret:.2f} of expert)")
        if best is None or abs(ret - mid) < abs(best[1][1] - mid):
            best = (c, scored)
        if abs(ret - mid) <= quarter:
            break
    return best


def select_policies(
    record: dict, *, medium_ratio=(1 / 3, 1 / 2), episodes: int = 20,
    action_noise: float = ACTION_NOISE, max_candidates: int = 24, log=print,
) -> dict:
    """Pick the expert and the medium checkpoint, scored as the datasets are rolled out.

    Every score here is the mean return on ``episodes`` episodes with Gaussian action noise
    ``action_noise`` (the expert and medium datasets' noise). The expert is the best of the four
    best periodically evaluated checkpoints. Medium candidates are the first ``max_candidates``
    evaluated checkpoints before the expert whose training-time evaluation lies in a window
    around the range (0.7 times its low end to 1.5 times its high end, the range being
    ``medium_ratio`` times the expert's score; all of them if none does). Scanned earliest first, the first one scoring in the central half of
    the range becomes medium; if none does, every iteration between two scored checkpoints that
    straddle the middle is scanned the same way, and otherwise the one closest to the middle is
    kept. Early, as D4RL's medium (a policy stopped part-way), and away from the edges so that
    the generated dataset stays inside the range despite episode-to-episode variance.
    """
    cfg = record["config"]
    env_id = env_entry(cfg["env"]).env_id
    ev = record["evals"]
    envs = [make_env(env_id) for _ in range(min(episodes, 16))]
    seeds = [episode_seed(cfg["seed"], 2 * 10**6, e) for e in range(episodes)]

    def score(it):
        return float(evaluate(env_id, _policy_at(record, it), seeds, n_envs=len(envs), envs=envs,
                              action_noise=action_noise).mean())

    cands = [int(ev["iteration"][i]) for i in np.argsort(-ev["return"], kind="stable")[:4]]
    scored = {it: score(it) for it in cands}
    expert_it = max(scored, key=scored.get)
    expert_ret = scored[expert_it]
    log(f"expert: iteration {expert_it}, return {expert_ret:.1f} with action noise {action_noise}")
    lo, hi = medium_ratio[0] * expert_ret, medium_ratio[1] * expert_ret
    before = [(int(it), float(r)) for it, r in zip(ev["iteration"], ev["return"]) if it < expert_it]
    if not before:
        raise RuntimeError("no evaluated checkpoint before the expert to serve as medium policy")
    window = [it for it, r in before if 0.7 * lo <= r <= 1.5 * hi] or [it for it, _ in before]
    coarse = {}

    def score_it(it):
        coarse[it] = score(it)
        return it, coarse[it]

    window = window[:max_candidates]
    # and the next evaluated checkpoint, so that a jump across the band can be refined below
    window += [it for it, _ in before if it > window[-1]][:1]
    best = _pick_medium(window, score_it, expert_ret, medium_ratio, log)
    mid, quarter = _medium_band(expert_ret, medium_ratio)
    if abs(best[1][1] - mid) > quarter:
        # no evaluated checkpoint in the band: look at every iteration between two scored ones
        # whose scores straddle the middle (earliest such pair first)
        its = sorted(coarse)
        fine = [i for a, b in zip(its, its[1:]) if (coarse[a] - mid) * (coarse[b] - mid) < 0
                for i in range(a + 1, b)][:max_candidates]
        if fine:
            refined = _pick_medium(fine, score_it, expert_ret, medium_ratio, log)
            if abs(refined[1][1] - mid) < abs(best[1][1] - mid):
                best = refined
    medium_it, medium_ret = best[1]
    log(f"medium: iteration {medium_it}, return {medium_ret:.1f} "
        f"({medium_ret / expert_ret:.2f} of expert)")
    return {
        "expert_iteration": expert_it,
        "expert_return": expert_ret,
        "medium_iteration": medium_it,
        "medium_return": medium_ret,
        "selection_action_noise": action_noise,
        "selection_episodes": episodes,
    }


def save_policies(record: dict, sel: dict, path: Path, command: str) -> Path:
    """Write the shipped policy file: expert, medium, and the medium-replay checkpoints."""
    h = record["history"]
    e, m = sel["expert_iteration"], sel["medium_iteration"]
    meta = {
        "algorithm": "ARS V2-t (torchrl_defog.datasets.ars)",
        "command": command,
        "config": record["config"],
        **sel,
        "replay_episodes_per_iteration": 2 * record["config"]["n_directions"],
        "replay_noise": record["config"]["noise"],
        "replay_action_noise": float(record["config"].get("action_noise", 0.0)),
        "training_timesteps": int(h["timesteps"][-1]),
        "training_seconds": float(h["seconds"][-1]),
    }
    f32 = np.float32
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path,
        expert_M=h["M"][e].astype(f32), expert_mean=h["mean"][e].astype(f32),
        expert_std=h["std"][e].astype(f32),
        medium_M=h["M"][m].astype(f32), medium_mean=h["mean"][m].astype(f32),
        medium_std=h["std"][m].astype(f32),
        # the policies rolled out by iterations 0 .. m-1 (before medium level was reached)
        replay_M=h["M"][:m].astype(f32), replay_mean=h["mean"][:m].astype(f32),
        replay_std=h["std"][:m].astype(f32), replay_length=h["length"][:m].astype(f32),
        replay_train_return=h["train_return"][:m].astype(f32),
        eval_iteration=record["evals"]["iteration"], eval_return=record["evals"]["return"],
        eval_timesteps=record["evals"]["timesteps"], eval_seconds=record["evals"]["seconds"],
        meta=np.array(json.dumps(meta)),
    )
    return path


def reselect_medium(
    path: Path, *, medium_ratio=(1 / 3, 1 / 2), episodes: int = 20,
    action_noise: float = ACTION_NOISE, grid: int = 24, log=print,
) -> dict:
    """Re-pick the medium policy of a policy file with the datasets' action noise.

    The expert and candidate checkpoints (about ``grid`` of the stored pre-medium iterations,
    and the current medium) are scored with Gaussian action noise ``action_noise`` on
    ``episodes`` episodes, as the expert and medium datasets are generated, and picked by the
    rule of ``select_policies``; the replay checkpoints are cut to the iterations before the new
    medium. The file is rewritten in place.
    """
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    meta = json.loads(str(data["meta"]))
    env_id = env_entry(meta["config"]["env"]).env_id
    envs = [make_env(env_id) for _ in range(min(episodes, 16))]
    seeds = [episode_seed(meta["config"]["seed"], 3 * 10**6, e) for e in range(episodes)]

    def score(prefix, i=None):
        get = (lambda k: data[f"{prefix}_{k}"]) if i is None else (lambda k: data[f"{prefix}_{k}"][i])
        pol = LinearPolicy(*(get(k).astype(np.float64) for k in ("M", "mean", "std")))
        return float(evaluate(env_id, pol, seeds, n_envs=len(envs), envs=envs,
                              action_noise=action_noise).mean())

    expert_ret = score("expert")
    n = len(data["replay_M"])
    cands = [("medium", None, n)] + [("replay", i, i) for i in range(0, n, max(1, n // grid))]
    cands.sort(key=lambda c: c[2])
    (prefix, i, _), (it, ret) = _pick_medium(
        cands, lambda c: (c[2], score(c[0], c[1])), expert_ret, medium_ratio, log)
    if prefix == "replay":
        for k in ("M", "mean", "std"):
            data[f"medium_{k}"] = data[f"replay_{k}"][i]
        for k in ("M", "mean", "std", "length", "train_return"):
            data[f"replay_{k}"] = data[f"replay_{k}"][:i]
        meta["medium_iteration"] = int(it)
    meta.update(medium_return=ret, expert_return=expert_ret, selection_action_noise=action_noise)
    data["meta"] = np.array(json.dumps(meta))
    np.savez_compressed(path, **data)
    log(f"medium (with action noise {action_noise}): iteration {meta['medium_iteration']}, "
        f"return {ret:.1f} ({ret / expert_ret:.2f} of expert {expert_ret:.1f})")
    return meta


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def reproduce_command(cfg: ARSConfig, completed_iterations: int) -> str:
    """The ``defog ars`` command that retrains exactly this run (flags that differ from the
    preset; ``--max-iterations`` is the number of iterations actually completed)."""
    from .ars_cmd import CLI_FLAGS

    preset = ARS_PRESETS[cfg.env]
    parts = ["defog ars", f"--env {cfg.env}"]
    if cfg.seed != preset.seed:
        parts.append(f"--seed {cfg.seed}")
    for flag in CLI_FLAGS:
        value = completed_iterations if flag == "max_iterations" else getattr(cfg, flag)
        if value != getattr(preset, flag):
            parts.append(f"--{flag.replace('_', '-')} {value}")
    return " ".join(parts)


def main(argv=None) -> None:
    """``python -m torchrl_defog.datasets.ars ...``: the same as ``defog ars ...``."""
    from . import ars_cmd

    p = argparse.ArgumentParser(prog="python -m torchrl_defog.datasets.ars", description=ars_cmd.HELP)
    ars_cmd.add_arguments(p)
    ars_cmd.run(p.parse_args(argv))


if __name__ == "__main__":
    main()
