"""Probes for issue #25 item 1: why DeFog scores 2.2 (a still cheetah) on halfcheetah-medium-replay.

Every part writes its result to its own JSON under ``--docs`` (default ``docs/probe_hcmr``) and
is skipped when that file exists, so the script resumes where it stopped. Training runs go to
``--out`` (default ``runs/probe_hcmr``, git-ignored); the dataset is generated there exactly as
``benchmarks/results.py`` generates it for the ``base`` grid (``collect_dataset(env, level,
seed=0, out=<out>/data)``, default size), and each run's config is
``results.run_config(setting, seed, run, out, "base", ...)`` (the ``<setting>-base`` preset, one
thread, no periodic eval).

Parts (``--parts``, default all, in this order):

- ``data``: the dataset's trajectory lengths, returns, return-to-go at trajectory starts and
  action statistics (also for ``--compare`` settings, e.g. hopper-medium-replay).
- ``train``: DT, and DeFog at each ``--train-rates`` (main stage and freeze-trunk stage both at
  that rate; at 0.8 this is the preset itself), seed ``--seed``.
- ``eval``: every agent (DT; DeFog main.pt = "main", final.pt = "final") at ``--test-rates``,
  ``--episodes`` episodes each (``evaluate_drop_rates``, seed 1000 + seed as in the grid).
- ``actions``: one eval episode per test rate with every step recorded: the policy's actions
  (mean |a|, per-dim mean/std, how they evolve), the return-to-go and drop span it is fed, the
  cheetah's forward velocity; against the dataset's actions. Also with the target set to the
  data's best return.
- ``teacher``: teacher-forced action error on dataset windows (``make_defog_buffer`` with the
  run's settings, windows at drop 0 and at 0.8), with the true past actions in the context and
  with past actions taken from other windows (how much each policy leans on past actions).
- ``trajdata``: per-trajectory statistics of the data (return, mean |a|, forward velocity: how
  many trajectories stand still) and what the data does after a context of tiny actions.
- ``kickstart``: the stall as an attractor: each policy acts after its first ``--kick-steps``
  steps were played by someone else (DT's own first actions at drop 0, replayed per episode; or
  zero actions) or got the datasets' action noise (std 0.1) added, at test drop 0 and 0.8
  (``--kick-rates``).
- ``targets``: the return-to-go target at evaluation: DT and DeFog at 0.8 (and the other rates)
  at test drop 0 conditioned on 1x, 2.5x, 5.1x (the preset's 12000), 10x and 20x the data's best.
- ``windows``: fraction of training windows (``make_defog_buffer``, rate 0.8, the run's
  context, batch, mask interval and seed) whose observations are all the trajectory's first frame.

    python benchmarks/probe_hcmr.py                       # everything (~45 min on one thread)
    python benchmarks/probe_hcmr.py --parts data windows  # the cheap parts only
    python benchmarks/probe_hcmr.py --table               # print the tables from the JSON files

Run it with one thread at low priority on a shared machine:
``OMP_NUM_THREADS=1 nice -n 10 python benchmarks/probe_hcmr.py``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

SETTING = "halfcheetah-medium-replay"
PARTS = ("data", "train", "eval", "actions", "teacher", "windows", "trajdata", "kickstart", "targets")


# -- helpers ---------------------------------------------------------------------------------
def _write(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    tmp.replace(path)


def _done(path: Path, force: bool) -> bool:
    if path.exists() and not force:
        print(f"  {path}: done, skipped")
        return True
    return False


def _q(t: torch.Tensor, qs=(0.1, 0.25, 0.5, 0.75, 0.9)) -> dict:
    t = t.double().flatten()
    return {f"q{int(q * 100)}": float(torch.quantile(t, q)) for q in qs}


def _ensure_data(out: Path, setting: str) -> None:
    import results  # benchmarks/results.py: the grid's own dataset generation

    results._ensure_dataset(out, setting)


def _cfg(out: Path, setting: str, seed: int, run: str):
    """The RunConfig of probe run ``run``: ``dt`` or ``defog<rate>``."""
    import results

    if run == "dt":
        return results.run_config(setting, seed, "dt", out, "base", 3000)
    rate = float(run[len("defog"):])
    return results.run_config(setting, seed, "defog", out, "base", 3000,
                              overrides={"drop_rate": rate, "finetune_drop_rate": rate})


def _run_names(args):
    return ["dt"] + [f"defog{r:g}" for r in args.train_rates]


def _run_dir(out: Path, setting: str, seed: int, run: str) -> Path:
    return out / "runs" / setting / f"seed{seed}" / run


def _agents(out: Path, setting: str, seed: int, run: str):
    """[(label, checkpoint path)] of a probe run."""
    rd = _run_dir(out, setting, seed, run)
    if run == "dt":
        return [("final", rd / "final.pt")]
    return [("main", rd / "main.pt"), ("final", rd / "final.pt")]


def _load_data(cfg):
    from torchrl_defog.families import family_for

    return family_for(cfg.env).load_data(cfg)


# -- part: data ------------------------------------------------------------------------------
def part_data(args, out: Path, docs: Path) -> None:
    from torchrl_defog.data import TrajectoryIndex

    for setting in [SETTING] + list(args.compare):
        path = docs / f"data_{setting}.json"
        if _done(path, args.force):
            continue
        t0 = time.perf_counter()
        _ensure_data(out, setting)
        cfg = _cfg(out, setting, args.seed, "defog0.8" if setting == SETTING else "dt")
        data, stats, info = _load_data(cfg)
        ti = TrajectoryIndex.from_data(data)
        lengths = ti.lengths
        reward = data["next", "reward"].reshape(-1).double()
        csum = torch.cat([reward.new_zeros(1), reward.cumsum(0)])
        returns = csum[ti.starts + ti.lengths] - csum[ti.starts]
        rtg = data["return_to_go"].reshape(-1)
        a = data["action"]
        lag1 = _lag1_autocorr(a, ti)
        res = {
            "setting": setting,
            "transitions": int(ti.num_transitions),
            "trajectories": int(ti.num_trajectories),
            "length": {"mean": float(lengths.float().mean()), "min": int(lengths.min()), "max": int(lengths.max()),
                       **_q(lengths), "frac_le_20": float((lengths <= 20).float().mean()),
                       "frac_le_50": float((lengths <= 50).float().mean()),
                       "frac_transitions_in_traj_le_50": float(lengths[lengths <= 50].sum() / lengths.sum())},
            "return": {"mean": float(returns.mean()), "max": float(returns.max()), "min": float(returns.min()),
                       **_q(returns)},
            "rtg_at_start": {"mean": float(rtg[ti.starts].mean()), "max": float(rtg[ti.starts].max()),
                             **_q(rtg[ti.starts])},
            "rtg_all": {"mean": float(rtg.mean()), "max": float(rtg.max()), **_q(rtg)},
            "target_return": cfg.target_return,
            "target_over_best": cfg.target_return / float(returns.max()),
            "rtg_scale": cfg.rtg_scale,
            "action": {"mean_abs": float(a.abs().mean()), "mean": a.mean(0).tolist(), "std": a.std(0).tolist(),
                       "frac_abs_gt_0.99": float((a.abs() > 0.99).float().mean()),
                       "lag1_autocorr": lag1},
            "obs_xvel": _xvel_stats(data["observation"], setting),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        _write(path, res)
        print(f"  {path}: written ({res['seconds']} s)")


def _lag1_autocorr(a: torch.Tensor, ti) -> list:
    """Per-dim lag-1 autocorrelation of actions within trajectories."""
    same = ~ti.traj_start[1:]
    x, y = a[:-1][same], a[1:][same]
    x = (x - x.mean(0)) / x.std(0)
    y = (y - y.mean(0)) / y.std(0)
    return (x * y).mean(0).tolist()


def _xvel_stats(obs: torch.Tensor, setting: str):
    # forward velocity of the torso: HalfCheetah obs[8], Hopper obs[5], Walker2d obs[8]
    idx = {"halfcheetah": 8, "hopper": 5, "walker2d": 8}[setting.split("-")[0]]
    v = obs[:, idx]
    return {"index": idx, "mean": float(v.mean()), **_q(v)}


# -- part: train -----------------------------------------------------------------------------
def part_train(args, out: Path, docs: Path) -> None:
    from torchrl_defog.trainers.recipe import train_run

    _ensure_data(out, SETTING)
    for run in _run_names(args):
        path = docs / f"train_{run}.json"
        rd = _run_dir(out, SETTING, args.seed, run)
        if _done(path, args.force) and (rd / "final.pt").exists():
            continue
        cfg = _cfg(out, SETTING, args.seed, run)
        t0 = time.perf_counter()
        if not (rd / "final.pt").exists():
            print(f"  training {run} (drop_rate {cfg.drop_rate if cfg.method == 'defog' else '-'}) into {rd}", flush=True)
            train_run(cfg, rd, resume=(rd / "checkpoint.pt").exists() or (rd / "config.json").exists(),
                      progress=False)
        secs = time.perf_counter() - t0
        logs = _last_losses(rd)
        _write(path, {"run": run, "method": cfg.method, "drop_rate": cfg.drop_rate,
                      "finetune_drop_rate": cfg.finetune_drop_rate, "steps": cfg.steps,
                      "finetune_steps": cfg.finetune_steps if cfg.method == "defog" else 0,
                      "train_s": round(secs, 1), **logs})
        print(f"  {run}: trained in {secs:.0f} s; {logs}", flush=True)


def _last_losses(rd: Path) -> dict:
    """Mean loss over the last 500 logged steps of the main stage and of the whole run."""
    import csv

    files = sorted((rd / "logs").rglob("*.csv"))
    out = {}
    for f in files:
        name = f.stem
        if "loss" not in name:
            continue
        rows = []
        with f.open() as fh:
            for row in csv.reader(fh):
                try:
                    rows.append((int(float(row[0])), float(row[1])))
                except (ValueError, IndexError):
                    pass
        if rows:
            out[f"{name}_last"] = rows[-1][1]
            main = [v for s, v in rows if 4000 <= s < 4500]
            if main:
                out[f"{name}_main_end"] = sum(main) / len(main)
    return out


# -- part: eval ------------------------------------------------------------------------------
def part_eval(args, out: Path, docs: Path) -> None:
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent

    for run in _run_names(args):
        for label, ckpt in _agents(out, SETTING, args.seed, run):
            path = docs / f"eval_{run}_{label}.json"
            if _done(path, args.force):
                continue
            if not ckpt.exists():
                print(f"  {ckpt} missing: train first")
                continue
            t0 = time.perf_counter()
            agent = load_agent(ckpt, name=f"{run} {label}")
            cfg = agent.cfg
            sweep = evaluate_drop_rates(agent.inference, cfg.env, drop_rates=args.test_rates, episodes=args.episodes,
                                        seed=1000 + args.seed, target_return=cfg.target_return,
                                        max_steps=1000, agent=agent.name, progress=False,
                                        reference=_reference(agent))
            rows = sweep.summary()
            _write(path, {"run": run, "checkpoint": label, "episodes": args.episodes,
                          "target_return": cfg.target_return, "summary": rows,
                          "episode_returns": [e["return"] for e in sweep.episodes],
                          "seconds": round(time.perf_counter() - t0, 1)})
            print(f"  {run} {label}: " + ", ".join(f"{r['drop_rate']:g}: {r['return_mean']:.0f} ({r['normalized_mean']:.1f})"
                                               for r in rows) + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)


def _reference(agent):
    from torchrl_defog.eval.sweep import ReferenceScores, _usable

    lo, hi = getattr(agent.stats, "ref_min_score", None), getattr(agent.stats, "ref_max_score", None)
    return ReferenceScores(float(lo), float(hi), f"dataset:{agent.cfg.dataset_id}") if _usable(lo, hi) else None


# -- part: actions ---------------------------------------------------------------------------
class _Wrapping:
    """An inference policy around ``self.inner`` for ``evaluate_drop_rates``: eval mode,
    parameters and the sweep's ``active`` rows go to the wrapped one."""

    def eval(self):
        self.inner.eval()
        return self

    def parameters(self):
        return self.inner.parameters()

    @property
    def active(self):
        return self.inner.active

    @active.setter
    def active(self, value):
        self.inner.active = value


class _Recorder(_Wrapping):
    """Wraps an inference policy for ``evaluate_drop_rates`` and records, per env step, what the
    policy is fed (observation, return-to-go, drop span) and the action it returns."""

    def __init__(self, inner):
        self.inner = inner
        self.steps = []

    def reset(self):
        self.inner.reset()
        self.steps = []

    def __call__(self, td):
        rec = {"observation": td["observation"].clone(), "return_to_go": td["return_to_go"].clone(),
               "drop_span": td.get("drop_span", torch.zeros(td.batch_size[0], 1)).clone()}
        td = self.inner(td)
        rec["action"] = td["action"].clone()
        self.steps.append(rec)
        return td


def _rollout_stats(steps, sub: int, xvel_idx: int, test_rate: float, data_action_std) -> dict:
    act = torch.stack([s["action"][sub] for s in steps])  # [T, A]
    obs = torch.stack([s["observation"][sub] for s in steps])
    rtg = torch.stack([s["return_to_go"][sub] for s in steps]).reshape(-1)
    span = torch.stack([s["drop_span"][sub] for s in steps]).reshape(-1).float()
    T = act.shape[0]

    def seg(lo, hi):
        a = act[lo:hi]
        return float(a.abs().mean()) if a.numel() else math.nan

    return {
        "test_rate": test_rate,
        "steps": T,
        "mean_abs_action": float(act.abs().mean()),
        "action_mean": act.mean(0).tolist(),
        "action_std": act.std(0).tolist(),
        "action_std_over_data_std": (act.std(0) / data_action_std).tolist(),
        "frac_abs_gt_0.99": float((act.abs() > 0.99).float().mean()),
        "mean_abs_action_by_phase": {"0-20": seg(0, 20), "20-100": seg(20, 100), "100-1000": seg(100, T)},
        "first_actions": act[:3].tolist(),
        "return_to_go_first_steps": rtg[:5].tolist(),
        "return_to_go_last": float(rtg[-1]),
        "mean_drop_span_seen": float(span.mean()),
        "forward_velocity_mean": float(obs[:, xvel_idx].mean()),
    }


def part_actions(args, out: Path, docs: Path) -> None:
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent

    data_path = docs / f"data_{SETTING}.json"
    if not data_path.exists():
        part_data(args, out, docs)
    dstats = json.loads(data_path.read_text())
    data_std = torch.tensor(dstats["action"]["std"])
    best = dstats["return"]["max"]
    for run in _run_names(args):
        for label, ckpt in _agents(out, SETTING, args.seed, run):
            path = docs / f"actions_{run}_{label}.json"
            if _done(path, args.force):
                continue
            if not ckpt.exists():
                continue
            t0 = time.perf_counter()
            agent = load_agent(ckpt, name=f"{run} {label}")
            res = {"run": run, "checkpoint": label, "data_action": dstats["action"], "rollouts": []}
            for target in (agent.cfg.target_return, best):
                rates = args.test_rates if target == agent.cfg.target_return else [0.0]
                rec = _Recorder(agent.inference)
                sweep = evaluate_drop_rates(rec, agent.cfg.env, drop_rates=rates, episodes=1, seed=1000 + args.seed,
                                            target_return=target, max_steps=1000, agent=agent.name, progress=False,
                                            reference=_reference(agent))
                for i, (rate, row) in enumerate(zip(rates, sweep.summary())):
                    r = _rollout_stats(rec.steps, i, 8, rate, data_std)
                    r.update(target_return=target, episode_return=row["return_mean"],
                             normalized=row["normalized_mean"])
                    res["rollouts"].append(r)
            res["seconds"] = round(time.perf_counter() - t0, 1)
            _write(path, res)
            r0 = res["rollouts"][0]
            print(f"  {run} {label}: drop 0 mean|a| {r0['mean_abs_action']:.3f} (data {dstats['action']['mean_abs']:.3f}), "
                  f"return {r0['episode_return']:.0f}  [{res['seconds']:.0f} s]", flush=True)


# -- part: teacher ---------------------------------------------------------------------------
@torch.no_grad()
def part_teacher(args, out: Path, docs: Path) -> None:
    from torchrl_defog.data import make_defog_buffer
    from torchrl_defog.trainers.recipe import load_agent

    cache = {}
    for run in _run_names(args):
        for label, ckpt in _agents(out, SETTING, args.seed, run):
            path = docs / f"teacher_{run}_{label}.json"
            if _done(path, args.force):
                continue
            if not ckpt.exists():
                continue
            t0 = time.perf_counter()
            agent = load_agent(ckpt)
            cfg = agent.cfg
            if "data" not in cache:
                cache["data"] = _load_data(cfg)[0]
            data = cache["data"]
            policy = agent.policy.eval()
            res = {"run": run, "checkpoint": label, "windows": {}}
            for rate in (0.0, 0.8):
                rb = make_defog_buffer(data, context_len=cfg.context_len, batch_size=256, drop_rate=rate,
                                       update_interval=cfg.update_interval, seed=12345)
                gen = torch.Generator().manual_seed(7)
                acc = {"true_past": [0.0, 0], "shuffled_past": [0.0, 0], "zero_pred": [0.0, 0],
                       "pred_abs": [0.0, 0], "last_pred_abs": [0.0, 0], "last_true_past": [0.0, 0],
                       "last_shuffled_past": [0.0, 0]}
                for _ in range(args.teacher_batches):
                    b = rb.sample()
                    mask = b["collector", "mask"]
                    target = b["action"].clone()
                    pred = policy(b.clone())["action"]
                    perm = torch.randperm(b.shape[0], generator=gen)
                    bs = b.clone()
                    bs["action"] = target[perm]
                    pred_s = policy(bs)["action"]
                    last = mask.sum(-1) - 1
                    rows = torch.arange(b.shape[0])
                    for key, p in (("true_past", pred), ("shuffled_past", pred_s), ("zero_pred", torch.zeros_like(pred))):
                        err = (p - target).pow(2).mean(-1)
                        acc[key][0] += float(err[mask].sum())
                        acc[key][1] += int(mask.sum())
                    for key, p in (("last_true_past", pred), ("last_shuffled_past", pred_s)):
                        err = (p[rows, last] - target[rows, last]).pow(2).mean(-1)
                        acc[key][0] += float(err.sum())
                        acc[key][1] += err.numel()
                    acc["pred_abs"][0] += float(pred.abs().mean(-1)[mask].sum())
                    acc["pred_abs"][1] += int(mask.sum())
                    acc["last_pred_abs"][0] += float(pred[rows, last].abs().mean(-1).sum())
                    acc["last_pred_abs"][1] += b.shape[0]
                res["windows"][f"{rate:g}"] = {k: s / max(n, 1) for k, (s, n) in acc.items()}
            res["seconds"] = round(time.perf_counter() - t0, 1)
            _write(path, res)
            w = res["windows"]
            print(f"  {run} {label}: mse drop0 {w['0']['true_past']:.4f} (shuffled past {w['0']['shuffled_past']:.4f}, "
                  f"zero {w['0']['zero_pred']:.4f}), drop0.8 {w['0.8']['true_past']:.4f}  [{res['seconds']:.0f} s]",
                  flush=True)


# -- part: trajdata --------------------------------------------------------------------------
def part_trajdata(args, out: Path, docs: Path) -> None:
    from torchrl_defog.data import TrajectoryIndex

    path = docs / f"traj_{SETTING}.json"
    if _done(path, args.force):
        return
    t0 = time.perf_counter()
    cfg = _cfg(out, SETTING, args.seed, "defog0.8")
    data = _load_data(cfg)[0]
    ti = TrajectoryIndex.from_data(data)
    a, obs = data["action"], data["observation"]
    reward = data["next", "reward"].reshape(-1).double()
    per = []
    for s_, l_ in zip(ti.starts.tolist(), ti.lengths.tolist()):
        sl = slice(s_, s_ + l_)
        per.append((float(reward[sl].sum()), float(a[sl].abs().mean()), float(obs[sl, 8].mean()),
                    float(a[s_:s_ + 20].abs().mean())))
    ret, mabs, vel, mabs20 = (torch.tensor(c) for c in zip(*per))
    still = vel.abs() < 0.2
    # windows of the data whose last 19 actions are tiny: what is the next action?
    K = cfg.context_len - 1
    absa = a.abs().mean(-1).double()
    cs = torch.cat([absa.new_zeros(1), absa.cumsum(0)])
    idx = torch.arange(K, ti.num_transitions)
    same_traj = ti.start_of[idx] <= idx - K
    idx = idx[same_traj]
    past = (cs[idx] - cs[idx - K]) / K  # mean |a| over the K steps before idx
    out_rows = {}
    for lo, hi in ((0.0, 0.03), (0.03, 0.06), (0.06, 0.1), (0.1, 0.2), (0.2, 0.4), (0.4, 2.0)):
        sel = (past >= lo) & (past < hi)
        if int(sel.sum()):
            out_rows[f"{lo:g}-{hi:g}"] = {"windows": int(sel.sum()), "frac": float(sel.float().mean()),
                                          "next_mean_abs_action": float(absa[idx[sel]].mean()),
                                          "next_fwd_vel": float(obs[idx[sel], 8].mean())}
    order = torch.argsort(torch.arange(len(per)))  # trajectories in data order = ARS iteration order
    thirds = [slice(0, 100), slice(100, 200), slice(200, 300)]
    res = {
        "setting": SETTING, "trajectories": len(per),
        "still_def": "|mean forward velocity| < 0.2",
        "frac_still": float(still.float().mean()),
        "still_mean_abs_action": float(mabs[still].mean()) if bool(still.any()) else None,
        "still_mean_return": float(ret[still].mean()) if bool(still.any()) else None,
        "moving_mean_abs_action": float(mabs[~still].mean()),
        "frac_traj_mean_abs_action_lt_0.05": float((mabs < 0.05).float().mean()),
        "frac_traj_mean_abs_action_lt_0.1": float((mabs < 0.1).float().mean()),
        "mean_abs_action_quantiles": _q(mabs),
        "first20_mean_abs_action_quantiles": _q(mabs20),
        "corr_return_mean_abs_action": float(torch.corrcoef(torch.stack([ret, mabs]))[0, 1]),
        "by_thirds_of_data_order": [{"mean_return": float(ret[order][t].mean()), "mean_abs_action": float(mabs[order][t].mean()),
                                     "frac_still": float(still[order][t].float().mean())} for t in thirds],
        "next_action_after_context_of_mean_abs": out_rows,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    _write(path, res)
    print(f"  {path}: {100 * res['frac_still']:.0f}% of trajectories stand still", flush=True)


# -- part: kickstart -------------------------------------------------------------------------
class _Lead(_Wrapping):
    """Plays ``lead[sub-env % episodes, t]`` for the first ``k`` steps instead of the policy's
    action, and writes it into the policy's context (so the context holds the actions taken)."""

    def __init__(self, inner, lead, k: int, episodes: int, add: bool = False):
        self.inner, self.lead, self.k, self.episodes, self.add = inner, lead, k, episodes, add
        self.t = 0

    def reset(self):
        self.inner.reset()
        self.t = 0

    def __call__(self, td):
        from torchrl_defog.modules.context import record_action

        td = self.inner(td)
        if self.t < self.k:
            n = td.batch_size[0]
            a = self.lead[torch.arange(n) % self.episodes, self.t].to(td["action"].dtype)
            if self.add:  # the policy's own action plus the lead (noise), in the action box
                a = (td["action"] + a).clamp(-1.0, 1.0)
            td["action"] = a
            pos = self.inner.context()["position"]
            self.inner._ctx["action"] = record_action(self.inner._ctx["action"], pos, a)
        self.t += 1
        return td


def part_kickstart(args, out: Path, docs: Path) -> None:
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent

    k = args.kick_steps
    lead_path = out / f"dt_lead_{k}.pt"
    if not lead_path.exists():
        dt = load_agent(_agents(out, SETTING, args.seed, "dt")[0][1])
        rec = _Recorder(dt.inference)
        evaluate_drop_rates(rec, dt.cfg.env, drop_rates=[0.0], episodes=args.episodes, seed=1000 + args.seed,
                            target_return=dt.cfg.target_return, max_steps=k, agent="dt lead", progress=False)
        lead = torch.stack([s["action"] for s in rec.steps[:k]], dim=1)  # [episodes, k, A]
        torch.save(lead, lead_path)
    dt_lead = torch.load(lead_path)
    for run in _run_names(args):
        for label, ckpt in _agents(out, SETTING, args.seed, run):
            if not ckpt.exists():
                continue
            for mode in ("dt", "zero", "noise"):
                path = docs / f"kick_{run}_{label}_{mode}{k}.json"
                if _done(path, args.force):
                    continue
                t0 = time.perf_counter()
                agent = load_agent(ckpt, name=f"{run} {label}")
                if mode == "noise":  # the datasets' action noise (std 0.1) on the policy's own actions
                    g = torch.Generator().manual_seed(1000 + args.seed)
                    lead = 0.1 * torch.randn(dt_lead.shape, generator=g)
                else:
                    lead = dt_lead if mode == "dt" else torch.zeros_like(dt_lead)
                pol = _Lead(agent.inference, lead, k, args.episodes, add=mode == "noise")
                sweep = evaluate_drop_rates(pol, agent.cfg.env, drop_rates=args.kick_rates, episodes=args.episodes,
                                            seed=1000 + args.seed, target_return=agent.cfg.target_return,
                                            max_steps=1000, agent=agent.name, progress=False,
                                            reference=_reference(agent))
                rows = sweep.summary()
                _write(path, {"run": run, "checkpoint": label, "lead": mode, "lead_steps": k, "summary": rows,
                              "episode_returns": [e["return"] for e in sweep.episodes],
                              "seconds": round(time.perf_counter() - t0, 1)})
                print(f"  {run} {label} lead {mode}{k}: " + ", ".join(
                    f"{r['drop_rate']:g}: {r['return_mean']:.0f} ({r['normalized_mean']:.1f})" for r in rows)
                    + f"  [{time.perf_counter() - t0:.0f} s]", flush=True)


# -- part: targets ---------------------------------------------------------------------------
def part_targets(args, out: Path, docs: Path) -> None:
    from torchrl_defog.eval import evaluate_drop_rates
    from torchrl_defog.trainers.recipe import load_agent

    best = json.loads((docs / f"data_{SETTING}.json").read_text())["return"]["max"]
    targets = [round(best), 6000.0, 12000.0, 24000.0, 48000.0]
    for run in _run_names(args):
        for label, ckpt in _agents(out, SETTING, args.seed, run):
            path = docs / f"targets_{run}_{label}.json"
            if _done(path, args.force) or not ckpt.exists():
                continue
            t0 = time.perf_counter()
            agent = load_agent(ckpt, name=f"{run} {label}")
            res = {"run": run, "checkpoint": label, "test_rate": 0.0, "episodes": args.episodes, "targets": {}}
            for target in targets:
                sweep = evaluate_drop_rates(agent.inference, agent.cfg.env, drop_rates=[0.0], episodes=args.episodes,
                                            seed=1000 + args.seed, target_return=float(target), max_steps=1000,
                                            agent=agent.name, progress=False, reference=_reference(agent))
                res["targets"][f"{target:g}"] = {"return_mean": sweep.summary()[0]["return_mean"],
                                                 "episode_returns": [e["return"] for e in sweep.episodes]}
            res["seconds"] = round(time.perf_counter() - t0, 1)
            _write(path, res)
            print(f"  {run} {label}: " + ", ".join(f"{t}: {v['return_mean']:.0f}" for t, v in res["targets"].items())
                  + f"  [{res['seconds']:.0f} s]", flush=True)


# -- part: windows ---------------------------------------------------------------------------
def part_windows(args, out: Path, docs: Path) -> None:
    from torchrl_defog.data import make_defog_buffer

    for setting in [SETTING] + list(args.compare):
        path = docs / f"windows_{setting}.json"
        if _done(path, args.force):
            continue
        t0 = time.perf_counter()
        _ensure_data(out, setting)
        import results

        cfg = results.run_config(setting, args.seed, "defog", out, "base", 3000)
        data = _load_data(cfg)[0]
        # the run's own buffer settings (DTMethod.build), at the preset's main-stage rate
        rb = make_defog_buffer(data, context_len=cfg.context_len, batch_size=cfg.batch_size, drop_rate=cfg.drop_rate,
                               update_interval=cfg.update_interval, length_weighted=cfg.length_weighted,
                               seed=cfg.seed * 1_000_003)
        traj = rb.sampler.trajectories
        n_win = all_first = last_first = 0
        valid_first_frac = []
        for _ in range(args.window_batches):
            b = rb.sample()
            idx, span, mask = b["index"], b["drop_span"].squeeze(-1), b["collector", "mask"]
            read = idx - span
            first = traj.start_of[idx]
            is_first = (read == first) | ~mask
            all_first += int(is_first.all(-1).sum())
            last = mask.sum(-1) - 1
            rows = torch.arange(idx.shape[0])
            last_first += int((read[rows, last] == first[rows, last]).sum())
            valid_first_frac.append(float(((read == first) & mask).sum() / mask.sum()))
            n_win += idx.shape[0]
        res = {
            "setting": setting, "drop_rate": cfg.drop_rate, "context_len": cfg.context_len,
            "batch_size": cfg.batch_size, "update_interval": cfg.update_interval, "windows": n_win,
            "frac_windows_all_first_frame": all_first / n_win,
            "frac_windows_last_obs_is_first_frame": last_first / n_win,
            "frac_valid_steps_showing_first_frame": sum(valid_first_frac) / len(valid_first_frac),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        _write(path, res)
        print(f"  {setting}: {100 * res['frac_windows_all_first_frame']:.2f}% of windows all first frame "
              f"[{res['seconds']} s]", flush=True)


# -- table -----------------------------------------------------------------------------------
def table(args, docs: Path) -> str:
    lines = ["| agent | train rate | " + " | ".join(f"test {r:g}" for r in args.test_rates) + " | train s |",
             "|---|---|" + "---|" * (len(args.test_rates) + 1)]
    for run in _run_names(args):
        tr = docs / f"train_{run}.json"
        secs = json.loads(tr.read_text())["train_s"] if tr.exists() else None
        labels = ["final"] if run == "dt" else ["main", "final"]
        for label in labels:
            p = docs / f"eval_{run}_{label}.json"
            if not p.exists():
                continue
            d = json.loads(p.read_text())
            by = {round(r["drop_rate"], 3): r for r in d["summary"]}
            cells = [f"{by[round(r, 3)]['normalized_mean']:.1f} ({by[round(r, 3)]['return_mean']:.0f})"
                     if round(r, 3) in by else "-" for r in args.test_rates]
            name = "DT" if run == "dt" else f"DeFog ({label})"
            rate = "-" if run == "dt" else run[len("defog"):]
            lines.append(f"| {name} | {rate} | " + " | ".join(cells) + f" | {secs if secs is not None else '-'} |")
    act = ["", "| agent | train rate | test 0: mean abs a | per-dim std / data std | fwd vel | return | target=best: return |",
           "|---|---|---|---|---|---|---|"]
    for run in _run_names(args):
        for label in (["final"] if run == "dt" else ["main", "final"]):
            p = docs / f"actions_{run}_{label}.json"
            if not p.exists():
                continue
            d = json.loads(p.read_text())
            r0 = [r for r in d["rollouts"] if r["test_rate"] == 0.0 and r["target_return"] != d["rollouts"][-1]["target_return"]]
            r0 = r0[0] if r0 else d["rollouts"][0]
            rb = d["rollouts"][-1]
            ratio = "/".join(f"{x:.2f}" for x in r0["action_std_over_data_std"])
            act.append(f"| {'DT' if run == 'dt' else 'DeFog (' + label + ')'} | {'-' if run == 'dt' else run[5:]} | "
                       f"{r0['mean_abs_action']:.3f} (data {d['data_action']['mean_abs']:.3f}) | {ratio} | "
                       f"{r0['forward_velocity_mean']:.2f} | {r0['episode_return']:.0f} | {rb['episode_return']:.0f} |")
    tf = ["", "| agent | train rate | MSE drop-0 windows | with shuffled past actions | MSE drop-0.8 windows | "
              "predict 0 | mean abs pred |", "|---|---|---|---|---|---|---|"]
    for run in _run_names(args):
        for label in (["final"] if run == "dt" else ["main", "final"]):
            p = docs / f"teacher_{run}_{label}.json"
            if not p.exists():
                continue
            w = json.loads(p.read_text())["windows"]
            tf.append(f"| {'DT' if run == 'dt' else 'DeFog (' + label + ')'} | {'-' if run == 'dt' else run[5:]} | "
                      f"{w['0']['true_past']:.4f} | {w['0']['shuffled_past']:.4f} | {w['0.8']['true_past']:.4f} | "
                      f"{w['0']['zero_pred']:.4f} | {w['0']['pred_abs']:.3f} |")
    kick = ["", f"| agent | train rate | " + " | ".join(
        f"{m} first {args.kick_steps} steps, test {r:g}" for m in ("own", "DT's", "zero", "own+noise") for r in args.kick_rates)
        + " |", "|---|---|" + "---|" * (4 * len(args.kick_rates))]
    for run in _run_names(args):
        for label in (["final"] if run == "dt" else ["main", "final"]):
            cells = []
            ev = docs / f"eval_{run}_{label}.json"
            if ev.exists():
                by = {round(r["drop_rate"], 3): r for r in json.loads(ev.read_text())["summary"]}
                cells += [f"{by[round(r, 3)]['return_mean']:.0f}" if round(r, 3) in by else "-" for r in args.kick_rates]
            else:
                cells += ["-"] * len(args.kick_rates)
            for mode in ("dt", "zero", "noise"):
                kp = docs / f"kick_{run}_{label}_{mode}{args.kick_steps}.json"
                if kp.exists():
                    by = {round(r["drop_rate"], 3): r for r in json.loads(kp.read_text())["summary"]}
                    cells += [f"{by[round(r, 3)]['return_mean']:.0f}" if round(r, 3) in by else "-" for r in args.kick_rates]
                else:
                    cells += ["-"] * len(args.kick_rates)
            kick.append(f"| {'DT' if run == 'dt' else 'DeFog (' + label + ')'} | {'-' if run == 'dt' else run[5:]} | "
                        + " | ".join(cells) + " |")
    tg = []
    for run in _run_names(args):
        for label in (["final"] if run == "dt" else ["main", "final"]):
            tp = docs / f"targets_{run}_{label}.json"
            if tp.exists():
                d = json.loads(tp.read_text())["targets"]
                if not tg:
                    tg = ["", "| agent | train rate | " + " | ".join(f"target {t}" for t in d) + " |",
                          "|---|---|" + "---|" * len(d)]
                tg.append(f"| {'DT' if run == 'dt' else 'DeFog (' + label + ')'} | {'-' if run == 'dt' else run[5:]} | "
                          + " | ".join(f"{v['return_mean']:.0f}" for v in d.values()) + " |")
    return "\n".join(lines + act + tf + kick + tg)


def plot(args, docs: Path) -> Path:
    """``kickstart.png``: return at test drop 0 and 0.8, own start against DT's first steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, own, led = [], {r: [] for r in args.kick_rates}, {r: [] for r in args.kick_rates}
    for run in _run_names(args):
        label = "final"
        ev, kp = docs / f"eval_{run}_{label}.json", docs / f"kick_{run}_{label}_dt{args.kick_steps}.json"
        if not (ev.exists() and kp.exists()):
            continue
        names.append("DT" if run == "dt" else f"DeFog {run[5:]}")
        e = {round(r["drop_rate"], 3): r["return_mean"] for r in json.loads(ev.read_text())["summary"]}
        k = {round(r["drop_rate"], 3): r["return_mean"] for r in json.loads(kp.read_text())["summary"]}
        for r in args.kick_rates:
            own[r].append(e.get(round(r, 3), float("nan")))
            led[r].append(k.get(round(r, 3), float("nan")))
    fig, axes = plt.subplots(1, len(args.kick_rates), figsize=(4.2 * len(args.kick_rates), 3.2), sharey=True)
    x = torch.arange(len(names)).float()
    for ax, r in zip(axes, args.kick_rates):
        ax.bar(x - 0.2, own[r], 0.4, label="own start")
        ax.bar(x + 0.2, led[r], 0.4, label=f"first {args.kick_steps} steps: DT's actions")
        ax.set_xticks(x.tolist(), names, rotation=30)
        ax.set_title(f"halfcheetah-medium-replay, test drop {r:g}")
        ax.axhline(0, color="k", lw=0.5)
    axes[0].set_ylabel(f"return (seed {args.seed}, {args.episodes} episodes)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = docs / "kickstart.png"
    fig.savefig(path, dpi=110)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/probe_hcmr")
    p.add_argument("--docs", default="docs/probe_hcmr")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train-rates", type=float, nargs="+", default=[0.0, 0.2, 0.5, 0.8])
    p.add_argument("--test-rates", type=float, nargs="+", default=[0.0, 0.5, 0.8])
    p.add_argument("--episodes", type=int, default=5)
    p.add_argument("--compare", nargs="*", default=["hopper-medium-replay"])
    p.add_argument("--parts", nargs="+", default=list(PARTS), choices=PARTS)
    p.add_argument("--teacher-batches", type=int, default=20)
    p.add_argument("--window-batches", type=int, default=500)
    p.add_argument("--kick-steps", type=int, default=50)
    p.add_argument("--kick-rates", type=float, nargs="+", default=[0.0, 0.8])
    p.add_argument("--force", action="store_true", help="redo parts whose JSON exists")
    p.add_argument("--table", action="store_true", help="only print the tables")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    out, docs = Path(args.out), Path(args.docs)
    if not args.table:
        for part in PARTS:
            if part in args.parts:
                t0 = time.perf_counter()
                print(f"[{time.strftime('%H:%M:%S')}] part {part}", flush=True)
                globals()[f"part_{part}"](args, out, docs)
                print(f"[{time.strftime('%H:%M:%S')}] part {part}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(table(args, docs))
    if "kickstart" in args.parts or args.table:
        print(f"wrote {plot(args, docs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
