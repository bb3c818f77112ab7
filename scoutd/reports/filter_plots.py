"""The paper's Figure 2 (deviation per sensor with the key-sensor cut) and Figure 3
(trajectory with the dropped sections dark, then distance and slope against step), drawn
from a ``SelectionResult``.

Owns: those two figures (``*_figure`` builds one, ``plot_*`` saves it as PNG). Must never:
recompute the selection.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.selection import SelectionResult
from scoutd.learning.views import view_unit
from scoutd.reports.figures import new_figure, save_png

KEY_COLOUR = "tab:green"
OTHER_COLOUR = "tab:blue"
UNINFORMATIVE_COLOUR = "darkgrey"
#: Kept steps are light and small, dropped steps dark and larger: the eye goes to what the
#: filter removed, and the ground-truth ring (drawn underneath, wider) stays visible round them.
KEPT_COLOUR = "tab:olive"
DROPPED_COLOUR = "black"
TRUTH_COLOUR = "tab:red"
#: Legends of the step panels sit beside them: inside they would cover the peaks they explain.
OUTSIDE_RIGHT = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8, "borderaxespad": 0.0}


def _units(result: SelectionResult) -> str:
    """Ranges and their differences are inches; a view with rates in it mixes units."""
    return "in" if view_unit(result.view) == "in" else "view units"


def deviation_figure(result: SelectionResult) -> Figure:
    """Figure 2: standard deviation of each sensor; key sensors, uninformative sensors and
    sensors of exactly zero deviation each marked, the key-sensor cut drawn."""
    names = list(result.sensor_names)
    fig, ax = new_figure((max(7.0, 0.42 * len(names) + 1.5), 4.6))
    dev = np.asarray(result.deviations, dtype=float)
    positions = np.arange(dev.size)
    keys = set(result.key_indices)
    colours = [
        KEY_COLOUR if i in keys else (UNINFORMATIVE_COLOUR if result.uninformative[i] else OTHER_COLOUR)
        for i in positions
    ]
    ax.bar(positions, dev, color=colours, zorder=2)
    handles: list = [Patch(color=KEY_COLOUR, label="key sensor"), Patch(color=OTHER_COLOUR, label="other sensor")]
    if np.any(result.uninformative):
        handles.append(Patch(color=UNINFORMATIVE_COLOUR, label="uninformative (no echo / constant)"))
    # A zero-height bar draws nothing: put a marker on the axis so the sensor is not mistaken
    # for a missing one.
    zero = np.flatnonzero(dev == 0.0)
    if zero.size:
        ax.scatter(
            zero,
            np.zeros(zero.size),
            marker="D",
            s=28,
            color=[colours[i] for i in zero],
            edgecolors="black",
            linewidths=0.8,
            zorder=4,
            clip_on=False,
            label="zero deviation",
        )
        handles.append(
            Line2D(
                [],
                [],
                marker="D",
                linestyle="none",
                markerfacecolor="white",
                markeredgecolor="black",
                label="zero deviation",
            )
        )
    for i in sorted(keys):
        ax.annotate(
            f"{dev[i]:.1f}",
            (i, dev[i]),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            color=KEY_COLOUR,
            fontweight="bold",
        )
    cut = ax.axhline(
        result.key_cut, color="tab:red", linestyle="--", zorder=3, label=f"key-sensor cut {result.key_cut:.2f}"
    )
    handles.append(cut)
    ax.set_xticks(positions, names, rotation=90, fontsize=7)
    for i, tick in enumerate(ax.get_xticklabels()):
        if i in keys:
            tick.set_color(KEY_COLOUR)
            tick.set_fontweight("bold")
    ax.set_xlim(-0.6, dev.size - 0.4)
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel("sensor")
    ax.set_ylabel(f"standard deviation ({_units(result)})")
    ax.set_title(
        f"Deviation per sensor ({result.view} view): key sensors {', '.join(result.key_names)}", fontsize=10, wrap=True
    )
    ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
    return fig


def plot_deviations(result: SelectionResult, out_png: str | Path) -> Path:
    """Figure 2 as a PNG at ``out_png``."""
    return save_png(deviation_figure(result), Path(out_png))


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) step of each run of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def selection_figure(demo: DemoArrays, result: SelectionResult) -> Figure:
    """Figure 3: the path with dropped steps dark and the ground truth ringed; then the
    distance to the characteristic vector (raw and smoothed) and its slope against the
    tolerance, with the dropped steps shaded behind both."""
    fig, (ax, ax_d, ax_s) = new_figure((12, 9), height_ratios=(2.2, 1, 1))
    dropped = ~np.asarray(result.keep, dtype=bool)
    truth = demo.label.astype(bool) if demo.label is not None else None
    pose = demo.pose
    if pose is not None:
        for n, (_, part) in enumerate(demo.episode_slices()):
            xy = pose[part, :2]
            keep = result.keep[part]
            ax.plot(xy[:, 0], xy[:, 1], color="lightgrey", linewidth=1, zorder=1, label="path" if n == 0 else None)
            ax.scatter(xy[keep, 0], xy[keep, 1], s=4, color=KEPT_COLOUR, zorder=3)
            ax.scatter(xy[~keep, 0], xy[~keep, 1], s=9, color=DROPPED_COLOUR, zorder=4)
        if truth is not None:
            ax.scatter(
                pose[truth, 0],
                pose[truth, 1],
                s=70,
                color=TRUTH_COLOUR,
                alpha=0.25,
                linewidths=0,
                zorder=2,
                label="ground truth: repositioning",
            )
        ax.scatter([], [], s=12, color=KEPT_COLOUR, label="kept")
        ax.scatter([], [], s=12, color=DROPPED_COLOUR, label="dropped (moving away)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="best", fontsize=8, framealpha=0.9)
        where = "true pose" if demo.meta.get("pose_source") == "true" else "odometry"
        ax.set_title(f"Trajectory ({where}): {result.kept_fraction:.0%} of {result.steps} steps kept")
    else:
        ax.text(0.5, 0.5, "no pose recorded", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()

    steps = np.arange(result.steps)
    for axes in (ax_d, ax_s):
        for n, (first, last) in enumerate(_spans(dropped)):
            axes.axvspan(
                first - 0.5, last + 0.5, color="black", alpha=0.12, lw=0, zorder=0, label="dropped" if n == 0 else None
            )
        if truth is not None:
            for n, (first, last) in enumerate(_spans(truth)):
                # A strip along the bottom edge: the ground truth to compare the shading with.
                axes.axvspan(
                    first - 0.5,
                    last + 0.5,
                    ymin=0.0,
                    ymax=0.05,
                    color=TRUTH_COLOUR,
                    alpha=0.6,
                    lw=0,
                    zorder=1,
                    label="ground truth: repositioning" if n == 0 else None,
                )
        axes.set_xlim(-0.5, max(result.steps - 0.5, 0.5))
    # The smoothed line is wide and pale underneath, the raw one thin and dark on top: where
    # they coincide both stay visible.
    ax_d.plot(steps, result.smoothed, color=OTHER_COLOUR, linewidth=2.6, alpha=0.55, zorder=2, label="smoothed")
    ax_d.plot(steps, result.distance, color="black", linewidth=0.7, zorder=3, label="distance to characteristic vector")
    ax_d.set_ylabel(f"distance ({_units(result)})")
    ax_d.set_title(
        f"Distance to the characteristic vector ({result.view} view, key sensors {', '.join(result.key_names)})",
        fontsize=10,
    )
    ax_d.legend(**OUTSIDE_RIGHT)
    ax_s.plot(steps, result.slope, color="tab:purple", linewidth=1, zorder=3, label="slope of smoothed distance")
    ax_s.axhline(
        result.tolerance,
        color="tab:red",
        linestyle="--",
        linewidth=1,
        zorder=2,
        label=f"tolerance {result.tolerance:.3g}/s",
    )
    ax_s.axhline(0.0, color="grey", linewidth=0.6, zorder=2)
    ax_s.set_xlabel("step")
    ax_s.set_ylabel(f"slope ({_units(result)}/s)")
    ax_s.set_title("Slope: a step is dropped while the distance grows faster than the tolerance", fontsize=10)
    ax_s.legend(**OUTSIDE_RIGHT)
    return fig


def plot_selection_trajectory(demo: DemoArrays, result: SelectionResult, out_png: str | Path) -> Path:
    """Figure 3 as a PNG at ``out_png``."""
    return save_png(selection_figure(demo, result), Path(out_png))
