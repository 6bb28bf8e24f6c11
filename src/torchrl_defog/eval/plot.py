"""Plots of return versus test drop rate, one line per agent (the paper's Figure 3)."""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Iterable, List, Optional, Union

__all__ = ["plot_drop_curves", "plot_drop_grid", "aggregate_seeds"]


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
        _draw_panel(ax, [r for r in rows if r["env"] == env], ykey, ekey)
        ax.set_title(env if title is None else f"{title} ({env})" if len(envs) > 1 else title)
        ax.set_xlabel("test frame drop rate")
        ax.set_ylabel("normalised score" if normalized else "return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def _nan_to_zero(v) -> float:
    return 0.0 if (v is None or (isinstance(v, float) and math.isnan(v))) else v


def _draw_panel(ax, rows, ykey: str, ekey: str, colors: Optional[dict] = None, agents=None) -> None:
    """One line per agent with a shaded +- ``ekey`` band; ``colors``/``agents`` fix the order and
    colour of each agent across panels."""
    by_agent = defaultdict(list)
    for r in rows:
        by_agent[r["agent"]].append(r)
    order = [a for a in agents if a in by_agent] if agents is not None else sorted(by_agent)
    for agent in order:
        # the curve: conditions that are a test rate ("0.3"); others (a rate drawn per episode,
        # "U(0,1)"; a Markov process) are points at their mean rate, labelled, off the curve
        curve = [r for r in by_agent[agent] if _is_rate(r.get("condition", 0.0))]
        rs = sorted(curve, key=lambda r: r["drop_rate"])
        x = [r["drop_rate"] for r in rs]
        y = [r[ykey] for r in rs]
        e = [_nan_to_zero(r.get(ekey, 0.0)) for r in rs]
        kw = {"color": colors[agent]} if colors and agent in colors else {}
        (line,) = ax.plot(x, y, marker="o", ms=3, label=agent, **kw)
        ax.fill_between(x, [a - b for a, b in zip(y, e)], [a + b for a, b in zip(y, e)],
                        color=line.get_color(), alpha=0.2)
        for r in by_agent[agent]:
            if not _is_rate(r.get("condition", 0.0)):
                ax.errorbar([r["drop_rate"]], [r[ykey]], yerr=[_nan_to_zero(r.get(ekey, 0.0))], fmt="D",
                            ms=5, color=line.get_color(), capsize=2)
                ax.annotate(str(r["condition"]), (r["drop_rate"], r[ykey]), textcoords="offset points",
                            xytext=(4, 4), fontsize=7, color=line.get_color())


def _is_rate(condition) -> bool:
    try:
        float(condition)
    except (TypeError, ValueError):
        return False
    return True


def _save(fig, path) -> Path:
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_drop_grid(
    rows: Iterable[dict],
    path: Union[str, Path],
    *,
    panels: Optional[List[str]] = None,
    agents: Optional[List[str]] = None,
    ncols: int = 3,
    normalized: bool = True,
    title: Optional[str] = None,
) -> Path:
    """Write the paper's Figure 3 layout: a grid of panels (one per ``env`` value of ``rows``,
    e.g. ``"hopper-medium"``), one curve per agent with a standard-error band, each agent in
    the same colour in every panel and one legend for the figure.

    Args:
        rows: summary rows (:func:`aggregate_seeds` output); ``env`` names the panel.
        path: PNG to write.
        panels: panel order (default: sorted ``env`` values); missing ones are left empty.
        agents: curve order and legend order (default: sorted agent names).
        ncols: panels per row.
        normalized: plot ``normalized_mean`` (D4RL score) instead of the raw return.

    Examples:
        >>> import tempfile, os
        >>> rows = [{"agent": a, "env": e, "drop_rate": d,
        ...          "normalized_mean": 50 - 40 * d * (a == "DT"),
        ...          "normalized_sem": 2.0} for a in ("DeFog", "DT")
        ...         for e in ("hopper-medium", "walker2d-medium") for d in (0.0, 0.5, 0.9)]
        >>> out = plot_drop_grid(rows, os.path.join(tempfile.mkdtemp(), "grid.png"), ncols=2)
        >>> out.stat().st_size > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(rows)
    if not rows:
        raise ValueError("no rows to plot")
    if ncols < 1:
        raise ValueError(f"ncols must be >= 1, got {ncols!r}")
    panels = list(panels) if panels is not None else sorted({r["env"] for r in rows})
    agents = list(agents) if agents is not None else sorted({r["agent"] for r in rows})
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colors = {a: cycle[i % len(cycle)] for i, a in enumerate(agents)}
    nrows = math.ceil(len(panels) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows + 0.6), squeeze=False)
    ykey, ekey = ("normalized_mean", "normalized_sem") if normalized else ("return_mean", "return_sem")
    for i, ax in enumerate(axes.flat):
        if i >= len(panels):
            ax.set_visible(False)
            continue
        _draw_panel(ax, [r for r in rows if r["env"] == panels[i]], ykey, ekey, colors, agents)
        ax.set_title(panels[i], fontsize=10)
        ax.grid(alpha=0.3)
        if i % ncols == 0:
            ax.set_ylabel("normalised score" if normalized else "return")
        if i // ncols == nrows - 1:
            ax.set_xlabel("test frame drop rate")
    handles = [plt.Line2D([], [], color=colors[a], marker="o", ms=3) for a in agents]
    height = 3.2 * nrows + 0.6
    fig.legend(handles, agents, loc="lower center", ncol=min(len(agents), 6), fontsize=9, frameon=False)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.45 / height, 1, 1))
    return _save(fig, path)
