"""Matplotlib figures for compare and experiments (Agg backend, headless)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from uam.metrics import BIN_WIDTH
from uam.params import SectorParams
from uam_baselines.evaluation.paper import by_controller


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


COLORS = {
    "none": "#7f7f7f",
    "fcfs": "#2ca02c",
    "mvp": "#17becf",
    "ppo": "#1f77b4",
    "masked": "#ff7f0e",
    "fast": "#b8860b",
    "d2ma": "#9467bd",
    "d2mav-a": "#d62728",
    "fcfs-blockage": "#006400",
    "robust": "#c71585",
    "stream": "#000080",
    "stream-mlp": "#8b4513",
}


_OTHERS = ("#8c564b", "#e377c2", "#bcbd22", "#000000", "#aec7e8", "#ffbb78", "#98df8a")
"""Colours for controllers outside the registry (a user's policy), none of the registry's."""


def color(name: str, i: int = 0) -> str:
    return COLORS.get(name, _OTHERS[i % len(_OTHERS)])


def plot_comparison(summaries: dict, path: Path, paper: dict | None = None, label: Callable[[str], str] = str) -> None:
    """Success, crossing time and commands per controller; black ticks at ``paper``'s figures
    (by controller; default :func:`uam_baselines.evaluation.paper.by_controller`)."""
    if paper is None:
        paper = by_controller()
    plt = pyplot()
    names = list(summaries)
    y = np.arange(len(names))
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.5 * len(names) + 1.8), sharey=True)
    s = [summaries[n] for n in names]
    rate = np.array([x["success_rate"] for x in s]) * 100
    lo = rate - np.array([x["success_ci_low"] for x in s]) * 100
    hi = np.array([x["success_ci_high"] for x in s]) * 100 - rate
    cols = [color(n, i) for i, n in enumerate(names)]
    axes[0].barh(y, rate, xerr=[np.maximum(lo, 0), np.maximum(hi, 0)], color=cols, capsize=3)
    axes[0].set_xlabel("success rate [%] (95 % Wilson CI)")
    axes[0].set_xlim(0, 105)
    ct = [x["mean_crossing_time"] for x in s]
    axes[1].barh(y, ct, color=cols)
    axes[1].set_xlabel("mean crossing time per aircraft [s]")
    axes[1].set_xlim(30, 80)
    axes[2].barh(y, [x["commands_per_aircraft"] for x in s], color=cols)
    axes[2].set_xlabel("commands per aircraft")
    for i, n in enumerate(names):
        p = paper.get(n)
        if p:
            axes[0].plot(100 * p["success_rate"], i, "k|", ms=14, mew=2)
            axes[1].plot(p["mean_crossing_time"], i, "k|", ms=14, mew=2)
    axes[0].set_yticks(y, [label(n) for n in names])
    axes[0].invert_yaxis()
    fig.suptitle("Paired comparison on identical seeded traffic (black ticks: the paper's figures)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_action_distribution(
    by: dict[str, list[dict]],
    path: Path,
    label: Callable[[str], str],
    title: str = "Commands by distance travelled (mean per episode)",
) -> None:
    """The paper's Figures 10 and 14: speed-ups and slow-downs by distance travelled."""
    plt = pyplot()
    if not by:
        fig, ax = plt.subplots(figsize=(6, 3))
        ax.text(0.5, 0.5, "no commands", ha="center")
        fig.savefig(path)
        plt.close(fig)
        return
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
    for i, (name, recs) in enumerate(by.items()):
        up = np.mean([r["speed_up_by_distance"] for r in recs], axis=0)
        down = np.mean([r["slow_down_by_distance"] for r in recs], axis=0)
        x = (np.arange(up.size) + 1) * BIN_WIDTH
        axes[0].plot(x, up, "-o", color=color(name, i), label=label(name), ms=3)
        axes[1].plot(x, down, "-o", color=color(name, i), label=label(name), ms=3)
    for ax, t in zip(axes, ("speed-up", "slow-down")):
        ax.set_title(t)
        ax.set_xlabel("distance travelled from the entry point [m] (bin upper bound)")
        ax.axvline(SectorParams().route_length, color="k", lw=0.8, ls=":")  # the end of the entry route
    axes[0].set_ylabel("commands per episode")
    axes[1].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
