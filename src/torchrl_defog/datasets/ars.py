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

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

# ARS_PRESETS, reproduce_command and save_policies are re-exported (imported from here)
from .ars_config import ARS_PRESETS, ARSConfig, reproduce_command  # noqa: F401
from .ars_files import _EVAL_KEYS, _HIST_KEYS, _load_checkpoint, _save_checkpoint, save_policies  # noqa: F401
from .ars_policy import LinearPolicy, _RunningMoments, _with_action_noise
from .registry import ACTION_NOISE, env_entry, normalized_score
from .rollout import episode_seed, make_env, run_episodes

__all__ = ["ARSConfig", "ARS_PRESETS", "LinearPolicy", "train_ars"]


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


if __name__ == "__main__":  # ``python -m torchrl_defog.datasets.ars ...``: the same as ``defog ars ...``
    import runpy

    runpy.run_module(f"{__package__}.ars_cmd", run_name="__main__", alter_sys=True)
