"""The paper's Figure 2 (deviation per sensor with the key-sensor cut) and Figure 3
(trajectory with the dropped sections dark), drawn from a ``SelectionResult``.

Owns: those two PNGs. Must never: recompute the selection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.selection import SelectionResult


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def plot_deviations(result: SelectionResult, out_png: str | Path) -> Path:
    """Figure 2: standard deviation of each sensor, key sensors marked, the cut drawn."""
    fig = Figure(figsize=(max(6.0, 0.32 * len(result.sensor_names)), 4.0), layout="constrained")
    ax = fig.add_subplot()
    dev = np.asarray(result.deviations, dtype=float)
    colours = ["tab:green" if i in result.key_indices else ("lightgrey" if result.uninformative[i] else "tab:blue")
               for i in range(dev.size)]
    ax.bar(range(dev.size), dev, color=colours)
    ax.axhline(result.key_cut, color="tab:red", linestyle="--", label=f"key-sensor cut {result.key_cut:.2f}")
    ax.set_xticks(range(dev.size), result.sensor_names, rotation=90, fontsize=7)
    ax.set_ylabel(f"standard deviation ({'in' if result.view == 'raw' else 'view units'})")
    ax.set_title("deviation per sensor: green = key sensor, grey = uninformative (no echo / constant)")
    ax.legend()
    return _save(fig, Path(out_png))


def plot_selection_trajectory(demo: DemoArrays, result: SelectionResult, out_png: str | Path) -> Path:
    """Figure 3: the path with dropped steps dark; distance and slope below it."""
    fig = Figure(figsize=(11, 7), layout="constrained")
    ax, ax_d = fig.subplots(2, 1, height_ratios=[2, 1])
    pose = demo.pose
    if pose is not None:
        for _, part in demo.episode_slices():
            xy = pose[part, :2]
            keep = result.keep[part]
            ax.plot(xy[:, 0], xy[:, 1], color="lightgrey", linewidth=1)
            ax.scatter(xy[keep, 0], xy[keep, 1], s=4, color="tab:olive", label=None)
            ax.scatter(xy[~keep, 0], xy[~keep, 1], s=6, color="black", label=None)
        ax.scatter([], [], s=8, color="tab:olive", label="kept")
        ax.scatter([], [], s=8, color="black", label="dropped (moving away)")
        if demo.label is not None:
            lab = demo.label.astype(bool)
            ax.scatter(pose[lab, 0], pose[lab, 1], s=30, facecolors="none", edgecolors="tab:red", linewidths=0.5,
                       label="ground truth: repositioning")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="best", fontsize=8)
        ax.set_title("trajectory: dark = filtered out")
    steps = np.arange(demo.steps)
    ax_d.plot(steps, result.distance, color="lightgrey", label="distance to characteristic vector")
    ax_d.plot(steps, result.smoothed, color="tab:blue", label="smoothed")
    dropped = ~result.keep
    ax_d.fill_between(steps, 0, np.nanmax(result.distance) if result.distance.size else 1, where=dropped,
                      color="black", alpha=0.15, step="mid", label="dropped")
    ax_d.set_xlabel("step")
    ax_d.set_ylabel("distance")
    ax_d.legend(loc="upper right", fontsize=8)
    return _save(fig, Path(out_png))
