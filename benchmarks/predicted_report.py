"""The report of the predicted-frame agents (benchmarks/predicted.py): tables, claims, the rule, a figure.

Built from the files git keeps under ``results/base/predicted/`` (each setting and seed's
``config.json``, ``timing.json``, ``dyn/dynamics.json`` and ``sweeps/*.json``), so it rebuilds
on a clean clone: ``python benchmarks/predicted.py --report``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import predicted as P
import results as grid

HIGHLIGHT = (0.0, 0.5, 0.8, 0.9)


def _is_bernoulli(condition) -> bool:
    try:
        float(condition)
        return True
    except (TypeError, ValueError):
        return False


def seed_dirs(out: Path) -> list:
    return sorted(p for p in Path(out).glob("*/seed*") if (p / "config.json").is_file())


def _swept(sd: Path) -> set:
    return {js.stem for js in (sd / "sweeps").glob("*.json")}


def counted_seed_dirs(out: Path) -> tuple:
    """The seed directories the tables read, and those left out as still running.

    A seed counts once every agent of ``predicted.AGENTS`` is swept on it, so that the agents of a
    setting are compared on the same seeds; a setting with no complete seed yet shows what it has.
    Returns ``(counted, in_progress)``, ``in_progress`` as ``(seed_dir, swept, of)`` triples.
    """
    full = {grid.sweep_stem(a) for a in P.AGENTS}
    by_setting: dict = {}
    for sd in seed_dirs(out):
        by_setting.setdefault(sd.parent.name, []).append(sd)
    counted, in_progress = [], []
    for dirs in by_setting.values():
        swept = {sd: _swept(sd) & full for sd in dirs}
        complete = [sd for sd in dirs if swept[sd] == full]
        if not complete:
            counted += dirs
            continue
        counted += complete
        in_progress += [(sd, len(swept[sd]), len(full)) for sd in dirs if sd not in complete]
    return sorted(counted), sorted(in_progress)


def load_rows(counted) -> list:
    """Per-seed summary rows of every sweep of the ``counted`` seed directories
    (:func:`counted_seed_dirs`), ``env`` the setting, ``bursty`` for Markov conditions."""
    from torchrl_defog.eval import DropRateSweep

    rows = []
    for sd in counted:
        cfg = json.loads((sd / "config.json").read_text())
        for js in sorted((sd / "sweeps").glob("*.json")):
            for r in DropRateSweep.from_json(js).summary():
                rows.append({**r, "env": cfg["setting"], "seed": int(cfg["seed"]),
                             "bursty": not _is_bernoulli(r["condition"])})
    return rows


def _fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def _mean(vals):
    vals = [v for v in vals if v is not None]
    return sum(vals) / len(vals) if vals else None


def _by(agg):
    return {(r["env"], r["agent"], r["condition"]): r for r in agg}


def open_loop_table(out: Path, settings) -> list:
    ks = (1, 5, 10, 20)
    lines = ["| setting | seeds | " + " | ".join(f"k={k} model / hold" for k in ks) + " | predictor CPU s |",
             "|---|---|" + "---|" * (len(ks) + 1)]
    for s in settings:
        reports = [json.loads(p.read_text()) for p in sorted(Path(out).glob(f"{s}/seed*/dyn/dynamics.json"))]
        if not reports:
            continue
        cells = []
        for k in ks:
            m = _mean([r["open_loop"]["model"][k - 1] for r in reports if len(r["open_loop"]["k"]) >= k])
            h = _mean([r["open_loop"]["hold"][k - 1] for r in reports if len(r["open_loop"]["k"]) >= k])
            cells.append(f"{m:.4f} / {h:.3f}" if m is not None else "n/a")
        cpu = _mean([r["cpu_s"] for r in reports])
        lines.append(f"| {s} | {len(reports)} | " + " | ".join(cells) + f" | {cpu:.0f} |")
    return lines


def score_table(agg, agg_b, settings, agents) -> list:
    by, by_b = _by(agg), {}
    for r in agg_b:
        by_b.setdefault((r["env"], r["agent"]), []).append(r)
    head = " | ".join(f"drop {d:g}" for d in HIGHLIGHT)
    lines = [f"| setting | agent | seeds | {head} | mean 0-0.9 | bursty mean (0.2 / 0.5 / 0.8) |",
             "|---|---|---|" + "---|" * (len(HIGHLIGHT) + 2)]
    for s in settings:
        for a in agents:
            rows = [r for r in agg if r["env"] == s and r["agent"] == a]
            if not rows:
                continue
            cells = [_fmt(by[(s, a, f"{d:g}")]["normalized_mean"]) if (s, a, f"{d:g}") in by else "n/a"
                     for d in HIGHLIGHT]
            bursty = sorted(by_b.get((s, a), []), key=lambda r: r["drop_rate"])
            b_mean = _mean([r["normalized_mean"] for r in bursty])
            b_cells = " / ".join(_fmt(r["normalized_mean"]) for r in bursty)
            lines.append(f"| {s} | {a} | {max(r['seeds'] for r in rows)} | " + " | ".join(cells)
                         + f" | {_fmt(grid._mean_over_rates(agg, s, a))} | {_fmt(b_mean)} ({b_cells}) |")
    return lines


def summary_table(agg, agg_b, common, agents) -> list:
    """One row per agent over the settings every agent has runs on: the means over settings of
    its mean over test rates, its scores at 0, 0.8 and 0.9 and its bursty mean; on how many of
    them it beats DeFog's mean over rates, passes claim 2, and loses claim 1 where DeFog holds it
    (the two conditions of the rule, for every agent)."""
    by = _by(agg)
    at = lambda s, a, d: by[(s, a, f"{d:g}")]["normalized_mean"] if (s, a, f"{d:g}") in by else None  # noqa: E731
    lines = [f"| agent (over {len(common)} settings) | mean 0-0.9 | drop 0 | drop 0.8 | drop 0.9 | bursty mean | "
             "beats DeFog's mean | claim 2 | claim 1 lost where DeFog holds it |", "|---|---|---|---|---|---|---|---|---|"]
    for a in agents:
        means = [grid._mean_over_rates(agg, s, a) for s in common]
        bursty = _mean([_mean([r["normalized_mean"] for r in agg_b if r["env"] == s and r["agent"] == a])
                        for s in common])
        beats = sum(1 for s, m in zip(common, means)
                    if m is not None and grid._mean_over_rates(agg, s, "DeFog") is not None
                    and m > grid._mean_over_rates(agg, s, "DeFog"))
        claim2 = sum(1 for s in common if grid.claims(agg, s, defog=a, main=a)[1][1])
        lost = [s for s in common if grid.claims(agg, s, defog="DeFog", main="DeFog")[0][1]
                and grid.claims(agg, s, defog=a, main=a)[0][1] is False]
        lines.append(f"| {a} | {_fmt(_mean(means))} | " + " | ".join(_fmt(_mean([at(s, a, d) for s in common]))
                                                              for d in (0.0, 0.8, 0.9))
                     + f" | {_fmt(bursty)} | {'-' if a == 'DeFog' else f'{beats} of {len(common)}'} | "
                       f"{claim2} of {len(common)} | {'-' if a == 'DeFog' else ', '.join(lost) or 'none'} |")
    return lines


def claims_table(agg, settings, agents) -> list:
    lines = ["| setting | " + " | ".join(f"{a}: 1 / 2" for a in agents) + " |", "|---|" + "---|" * len(agents)]
    cell = lambda ok: "PASS" if ok else "FAIL" if ok is not None else "n/a"  # noqa: E731
    for s in settings:
        cells = []
        for a in agents:
            c = grid.claims(agg, s, defog=a, main=a)
            cells.append(f"{cell(c[0][1])} / {cell(c[1][1])} ({c[1][2]})")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    return lines


def cost_table(counted, settings) -> list:
    """CPU seconds per setting over the ``counted`` seeds (a seed still running has paid only part
    of its cost)."""
    lines = ["| setting | seeds | predictor | DeFog on predicted fills (train) | grid runs remade (DT + DeFog + "
             "TD3+BC) | one sweep, held frame / predicted (mean) |", "|---|---|---|---|---|---|"]
    for s in settings:
        ts = [json.loads((sd / "timing.json").read_text()) for sd in counted
              if sd.parent.name == s and (sd / "timing.json").is_file()]
        if not ts:
            continue
        remade = _mean([sum(t.get(f"{r}_remade_cpu_s", 0.0) for r in P.GRID_RUNS) for t in ts])
        held = _mean([t.get(f"sweep_cpu_s/{a}") for t in ts for a, v in P.AGENTS.items() if v[2] is None])
        pred = _mean([t.get(f"sweep_cpu_s/{a}") for t in ts for a, v in P.AGENTS.items() if v[2] is not None])
        lines.append(f"| {s} | {len(ts)} | {_fmt(_mean([t.get('dyn_cpu_s') for t in ts]))} | "
                     f"{_fmt(_mean([t.get('defog_pred_train_cpu_s') for t in ts]))} | {_fmt(remade)} | "
                     f"{_fmt(held)} / {_fmt(pred)} |")
    return lines


def same_as_grid(rows, grid_out: Path) -> list:
    """The as-is agents' Bernoulli means here against the grid's own sweeps of the same runs."""
    checked, differ = 0, []
    mine = {(r["env"], r["seed"], r["agent"], r["condition"]): r["return_mean"] for r in rows if not r["bursty"]}
    for (s, seed, a, cond), v in mine.items():
        run = P.AGENTS[a][0] if a in P.AGENTS and P.AGENTS[a][2] is None else None
        if run is None:
            continue
        path = grid.sweep_path(grid_out, s, seed, run, a)
        if not path.is_file():
            continue
        from torchrl_defog.eval import DropRateSweep

        ref = {r["condition"]: r["return_mean"] for r in DropRateSweep.from_json(path).summary()}
        if cond in ref:
            checked += 1
            if abs(ref[cond] - v) > 1e-6 * max(1.0, abs(v)):
                differ.append(f"{s} seed {seed} {a} at {cond}: {v:.1f} here, {ref[cond]:.1f} in the grid")
    mean_gap = (sum(abs(float(d.split(": ")[1].split(" here")[0]) - float(d.split(", ")[-1].split(" in")[0]))
                    for d in differ) / len(differ)) if differ else 0.0
    return [f"Of {checked} (setting, seed, agent, rate) means of the held-frame agents, {checked - len(differ)} equal "
            "the grid's own sweeps of the same runs" + (": " + "; ".join(differ[:5]) if differ else ".")
            + (f" (mean gap {mean_gap:.1f} in return). The grid's checkpoints are deterministic from their configs on "
               "one CPU; where they were remade here on another CPU (the grid's came from an AVX2-only EPYC), "
               "the kernels round differently and the trained weights differ slightly, so every agent of a "
               "setting is swept with the same remade checkpoint (the held-frame agent and its `+ predictor` "
               "row agree at drop 0)." if differ else "")]


START = "<!-- predicted-frames: start (benchmarks/predicted.py --report writes it) -->"
END = "<!-- predicted-frames: end -->"


def running_line(running) -> str:
    """One sentence naming the seeds still running, which the tables leave out."""
    named = [f"{sd.parent.name} seed {sd.name[4:]} ({n} of {of} agents swept)" for sd, n, of in running]
    return f"Still running, not counted yet: {', '.join(named)}."


def update_results_page(page: Path, out: Path, common, table, verdict: str, settings, counted, running) -> None:
    """The results page's predicted-frame summary, between its two markers, from the report."""
    text = page.read_text()
    if START not in text or END not in text:
        return
    rel = Path(out).as_posix()
    seeds = sorted({int(sd.name[4:]) for sd in counted if sd.name[4:].isdigit()})
    block = [
        START,
        "",
        f"Settings with runs (seeds {', '.join(map(str, seeds))}): {', '.join(settings)}; the table averages the "
        f"{len(common)} that every agent",
        f"has ({', '.join(common)}). The whole report, its figure and how it was produced:",
        f"[{rel}/RESULTS.md]({rel}/RESULTS.md).",
        *([running_line(running)] if running else []),
        "",
        *table,
        "",
        verdict,
        "",
        END,
    ]
    head, rest = text.split(START, 1)
    page.write_text(head + "\n".join(block) + rest.split(END, 1)[1])


def write_report(out: Path, grid_out: Path = Path("results/base"), results_page=None) -> Path:
    from torchrl_defog.eval import aggregate_seeds, plot_drop_grid

    out = Path(out)
    counted, running = counted_seed_dirs(out)
    rows = load_rows(counted)
    if not rows:
        raise SystemExit(f"no sweeps under {out}: run python benchmarks/predicted.py first")
    agg = aggregate_seeds([r for r in rows if not r["bursty"]])
    agg_b = aggregate_seeds([r for r in rows if r["bursty"]])
    all9 = [f"{e}-{lv}" for e in grid.ENVS for lv in grid.LEVELS]
    settings = [s for s in all9 if any(r["env"] == s for r in agg)]
    agents = [a for a in P.AGENTS if any(r["agent"] == a for r in agg)]
    fig = plot_drop_grid(agg, out / "predicted_grid.png", panels=settings, agents=agents,
                         title="predicted lost frames: return versus test drop rate (base, mean ± s.e. over seeds)")
    # the best agent by its mean over the settings every agent has runs on (a fair comparison while
    # some agents' runs are still missing on some settings)
    common = [s for s in settings if all(grid._mean_over_rates(agg, s, a) is not None for a in agents)] or settings
    means = {a: _mean([grid._mean_over_rates(agg, s, a) for s in common]) for a in agents}
    best = max((a for a in agents if a != "DeFog"), key=lambda a: means[a] if means[a] is not None else -1e9)
    verdict, decision = grid.default_verdict(agg, all9, agent=best, label=best, versus="DeFog",
                                             becomes="becomes what defog quickstart trains and shows",
                                             stays="DeFog (held frames) stays the quickstart's agent",
                                             base=("DeFog", "DeFog"))
    ts = [json.loads((sd / "timing.json").read_text()) for sd in seed_dirs(out) if (sd / "timing.json").is_file()]
    codes, cpus = sorted({t.get("code", "?") for t in ts}), sorted({t.get("cpu", "?") for t in ts})
    dev = [s for s in settings if s in P.DEV_SETTINGS]
    lines = [
        "# Predicted lost frames: a learned dynamics model fills the frames the link loses",
        "",
        "How it was produced: `python benchmarks/predicted.py` (then `--report`), `base` presets, the package's",
        "own datasets, 10 evaluation episodes per test condition and seed, the same episode seeds and drop",
        f"draws for every agent (evaluation seed 1000 + seed). Code {', '.join(codes)}; CPU {', '.join(cpus)}; one",
        "torch thread per run. D4RL-normalised scores, mean over seeds. The predictor's recipe",
        f"({', '.join(f'{k}={v}' for k, v in P.DYNAMICS.items())}) was fixed on the development settings",
        f"{', '.join(P.DEV_SETTINGS)}, named before any run; the other settings run it without retuning.",
        f"Settings with runs: {', '.join(settings)} (development: {', '.join(dev) or 'none'}).",
        *([running_line(running)] if running else []),
        "",
        "Agents (what each sees on a lost frame): the held-frame agents (DT, DeFog, TD3+BC) the last delivered",
        "frame; `+ predictor` the same checkpoints with `PredictedFrameTransform` at test time, the frame",
        "predicted from the last delivered one through the actions sent since, the return-to-go held;",
        "`DeFog + predictor` gives the predicted frame span 0, `(span kept)` the true drop span;",
        "`DeFog, predicted fills` is trained on windows whose dropped frames are the model's rollouts",
        "through the dataset's actions (spans kept) and tested with the predictor, spans kept.",
        "",
        f"![return versus drop rate]({fig.name})",
        "",
        "## In short",
        "",
        f"Means over the settings every agent has runs on ({', '.join(common)}), D4RL-normalised.",
        "",
        *summary_table(agg, agg_b, common, agents),
        "",
        "## Scores",
        "",
        "Bursty: Markov drops with a mean burst of 10 frames, stationary drop rate 0.2, 0.5 and 0.8.",
        "",
        *score_table(agg, agg_b, settings, agents),
        "",
        "## The paper's claims with each agent in DeFog's place",
        "",
        "1: the agent at drop 0 within 10% of DT at 0 (or above). 2: the agent keeps >= 70% of its drop-0",
        "score at 0.8 while DT keeps <= 40%.",
        "",
        *claims_table(agg, settings, agents),
        "",
        "## The default, by rule",
        "",
        f"The agent with the best mean over test rates and the {len(common)} settings every agent has runs on "
        f"(DeFog aside) is `{best}` "
        f"({_fmt(means[best])}; DeFog {_fmt(means.get('DeFog'))}). It becomes the quickstart's agent if it",
        "beats DeFog on the mean over test rates on at least 6 of 9 settings and loses claim 1 on none where",
        "DeFog holds it.",
        "",
        *verdict,
        "",
        "## The predictor: open-loop error on held-out episodes",
        "",
        "Mean squared error per feature in units of the dataset's standard deviation, k steps after the",
        "last delivered frame, rolled through the true actions; `hold` is the error of the held frame.",
        "",
        *open_loop_table(out, settings),
        "",
        "## Cost (CPU seconds per run, mean over seeds)",
        "",
        *cost_table(counted, settings),
        "",
        *same_as_grid(rows, grid_out),
        "",
    ]
    (out / "RESULTS.md").write_text("\n".join(lines))
    page = Path(results_page) if results_page is not None else None
    if page is not None and page.is_file():
        update_results_page(page, out, common, summary_table(agg, agg_b, common, agents), verdict[-1], settings,
                            counted, running)
    (out / "summary.json").write_text(json.dumps({"bernoulli": agg, "bursty": agg_b, "decision": decision,
                                                  "best": best}, indent=1))
    return out / "RESULTS.md"
