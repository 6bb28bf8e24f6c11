"""Plots of return versus test drop rate, one line per agent (the paper's Figure 3)."""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Iterable, List, Optional, Union

__all__ = ["plot_drop_curves", "aggregate_seeds"]


def aggregate_seeds(rows: Iterable[dict]) -> List[dict]:
    """Average summary rows of several seeds: mean over seeds of the per-seed means, with the
    standard error across seeds (what the paper's shaded areas show)."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["agent"], r["env"], r["condition"])].append(r)
    out = []
    for (agent, env, cond), rs in groups.items():
        vals = [r["return_mean"] for r in rs]
        norm = [r["normalized_mean"] for r in rs]
        n = len(vals)
        mean = sum(vals) / n
        std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (n - 1)) if n > 1 else 0.0
        nmean = sum(norm) / n
        nstd = math.sqrt(sum((v - nmean) ** 2 for v in norm) / (n - 1)) if n > 1 else 0.0
        out.append({
            "agent": agent, "env": env, "condition": cond, "drop_rate": rs[0]["drop_rate"],
            "seeds": n, "return_mean": mean, "return_sem": std / math.sqrt(n) if n > 1 else rs[0].get("return_sem", 0.0),
            "normalized_mean": nmean, "normalized_sem": nstd / math.sqrt(n) if n > 1 else rs[0].get("normalized_sem", 0.0),
        })
    return out


def plot_drop_curves(
    rows: Iterable[dict],
    path: Union[str, Path],
    *,
    title: Optional[str] = None,
    normalized: bool = False,
) -> Path:
    """Write a PNG of return (or normalised score) versus drop rate, one line per agent with a
    shaded standard-error band. ``rows`` are summary rows (``DropRateSweep.summary()`` or
    :func:`aggregate_seeds`), possibly for several envs (one panel each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(rows)
    if not rows:
        raise ValueError("no rows to plot")
    envs = sorted({r["env"] for r in rows})
    fig, axes = plt.subplots(1, len(envs), figsize=(4.6 * len(envs), 3.6), squeeze=False)
    ykey, ekey = ("normalized_mean", "normalized_sem") if normalized else ("return_mean", "return_sem")
    for ax, env in zip(axes[0], envs):
        by_agent = defaultdict(list)
        for r in rows:
            if r["env"] == env:
                by_agent[r["agent"]].append(r)
        for agent, rs in sorted(by_agent.items()):
            rs = sorted(rs, key=lambda r: r["drop_rate"])
            x = [r["drop_rate"] for r in rs]
            y = [r[ykey] for r in rs]
            e = [r.get(ekey, 0.0) or 0.0 for r in rs]
            e = [0.0 if (v is None or (isinstance(v, float) and math.isnan(v))) else v for v in e]
            (line,) = ax.plot(x, y, marker="o", ms=3, label=agent)
            ax.fill_between(x, [a - b for a, b in zip(y, e)], [a + b for a, b in zip(y, e)],
                            color=line.get_color(), alpha=0.2)
        ax.set_title(env if title is None else f"{title} ({env})" if len(envs) > 1 else title)
        ax.set_xlabel("test frame drop rate")
        ax.set_ylabel("normalised score" if normalized else "return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
