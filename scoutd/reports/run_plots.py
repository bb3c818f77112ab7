"""Trajectories of autonomous runs with the monitor's alerts marked (the paper's Figures 4
and 6), and the experiment's comparison panels.

Owns: those PNGs. Must never: compute metrics or alerts.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure


def _walls(ax, world) -> None:
    if world is None:
        return
    for x1, y1, x2, y2 in np.asarray(world.walls):
        ax.plot([x1, x2], [y1, y2], color="dimgrey", linewidth=2)


def plot_run(path_xy: np.ndarray, alerts_xy: list, out_png: str | Path, *, title: str, world=None,
             ideal_path=None) -> Path:
    fig = Figure(figsize=(10, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    _walls(ax, world)
    if ideal_path is not None:
        ideal = np.asarray(ideal_path)
        ax.plot(ideal[:, 0], ideal[:, 1], linestyle="--", color="tab:green", label="ideal trajectory")
    if len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], color="tab:blue", label="robot")
    for n, (x, y) in enumerate(alerts_xy):
        ax.axvline(x, color="tab:red", linewidth=1, label="monitor alert" if n == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out


def plot_comparison(runs: dict[str, list[np.ndarray]], out_png: str | Path, *, title: str, world=None,
                    ideal_path=None) -> Path:
    """One panel per training set (e.g. unfiltered / filtered / hand-filtered), all runs overlaid."""
    fig = Figure(figsize=(12, 3.2 * len(runs)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(runs), 1, squeeze=False)[:, 0]
    for ax, (name, paths) in zip(axes, runs.items()):
        _walls(ax, world)
        if ideal_path is not None:
            ideal = np.asarray(ideal_path)
            ax.plot(ideal[:, 0], ideal[:, 1], linestyle="--", color="tab:green")
        for xy in paths:
            if len(xy):
                ax.plot(xy[:, 0], xy[:, 1], linewidth=1, alpha=0.7)
        ax.set_title(f"{title}: {name}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m)")
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return out
