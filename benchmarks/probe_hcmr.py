"""The halfcheetah-medium-replay probe's report: its tables and figure, rebuilt from its results.

Why DeFog scores 2.2 (a still cheetah) on halfcheetah-medium-replay is answered in RESULTS.md
("Why DeFog scores 2.2 on halfcheetah-medium-replay"). The probes behind that conclusion were a
one-time diagnostic (the ``base`` preset at one thread, seed 0: DT and DeFog at train rates 0,
0.2, 0.5 and 0.8, evaluated at test drop 0, 0.5 and 0.8 with 5 episodes, env seeds 1000-1004);
their code is in the repository's history (``git log -- benchmarks/probe_hcmr.py``) and their
results are kept in ``docs/probe_hcmr/``, one JSON per result:

- ``data_<setting>.json``, ``traj_<setting>.json``, ``windows_<setting>.json``: the dataset's
  trajectories, returns, actions, forward velocities, and the training windows at rate 0.8;
- ``train_<run>.json``: each run's training time and last losses (``run``: ``dt``,
  ``defog<rate>``);
- ``eval_<run>_<main|final>.json``: the drop-rate sweep of each checkpoint (a ``DropRateSweep``);
- ``actions_<run>_<label>.json``: one recorded episode per test rate (actions, forward velocity);
- ``teacher_<run>_<label>.json``: teacher-forced action error on dataset windows;
- ``kick_<run>_<label>_<dt|zero|noise>50.json``: the sweep after the first 50 steps were played
  by DT's own first actions, zero actions, or the policy's own with the data's noise;
- ``targets_<run>_<label>.json``: returns under other return-to-go targets.

This script rebuilds ``tables.md`` (every table the report quotes) and ``kickstart.png`` from
them; ``--check`` exits 1 if ``tables.md`` is not what the results give:

    python benchmarks/probe_hcmr.py            # print the tables, write kickstart.png
    python benchmarks/probe_hcmr.py --check    # tables.md agrees with the JSON results
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import torch

DOCS = Path(__file__).resolve().parent.parent / "docs" / "probe_hcmr"
#: the settings the probes ran with (their results are keyed by them)
PROBED = SimpleNamespace(seed=0, train_rates=[0.0, 0.2, 0.5, 0.8], test_rates=[0.0, 0.5, 0.8], episodes=5,
                         kick_steps=50, kick_rates=[0.0, 0.8])


def _run_names(args):
    return ["dt"] + [f"defog{r:g}" for r in args.train_rates]


def table(docs: Path, args=PROBED) -> str:
    """The report's tables (``tables.md``), from the JSON results in ``docs``."""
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


def plot(docs: Path, args=PROBED) -> Path:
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
    p.add_argument("--docs", default=str(DOCS), help="the directory of the probe's results")
    p.add_argument("--check", action="store_true", help="compare tables.md with the results; write nothing")
    args = p.parse_args(argv)
    docs = Path(args.docs)
    tables = table(docs)
    if args.check:
        if (docs / "tables.md").read_text().rstrip("\n") != tables:
            print(f"{docs / 'tables.md'} differs from what the JSON results give", file=sys.stderr)
            return 1
        print(f"{docs / 'tables.md'} agrees with the results")
        return 0
    print(tables)
    print(f"wrote {plot(docs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
