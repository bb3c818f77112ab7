"""Trajectories of autonomous runs with the monitor's alerts and the hand-over to a person
marked (the paper's Figures 4 and 6), and the experiment's comparison panels.

Owns: those figures (``*_figure`` builds one, ``plot_*`` saves it as PNG). Must never:
compute metrics or alerts.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from scoutd.reports.figures import new_figure, save_png

WALL_COLOUR = "dimgrey"
IDEAL_COLOUR = "tab:green"
ROBOT_COLOUR = "tab:blue"
PERSON_COLOUR = "tab:orange"
ALERT_COLOUR = "tab:red"


@dataclass(frozen=True)
class RunPath:
    """One run as the comparison figure draws it: where it went and how it ended."""

    xy: np.ndarray  # (T, 2) metres
    demo_set: int
    seed: int
    failed: bool = False
    collisions: int = 0


def _walls(ax, world) -> list:
    if world is None:
        return []
    for x1, y1, x2, y2 in np.asarray(world.walls):
        ax.plot([x1, x2], [y1, y2], color=WALL_COLOUR, linewidth=2, zorder=1)
    return [Line2D([], [], color=WALL_COLOUR, linewidth=2, label="walls")]


def _ideal(ax, ideal_path) -> list:
    if ideal_path is None:
        return []
    ideal = np.asarray(ideal_path)
    ax.plot(ideal[:, 0], ideal[:, 1], linestyle="--", color=IDEAL_COLOUR, zorder=2)
    return [Line2D([], [], linestyle="--", color=IDEAL_COLOUR, label="ideal path")]


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def run_figure(
    path_xy: np.ndarray, alerts_xy: list, *, title: str, world=None, ideal_path=None, handover: np.ndarray | None = None
) -> Figure:
    """One run: the path (the stretches a person drove after a hand-over in another colour),
    the ideal path, the walls and a mark where each monitor alert came (at the true pose; a
    full-height line there read as a wall in worlds whose path turns, such as the room).

    ``handover`` is a bool per point of ``path_xy``, True while a person had control.
    """
    fig, ax = new_figure((11, 4.8))
    handles = _walls(ax, world) + _ideal(ax, ideal_path)
    path_xy = np.asarray(path_xy, dtype=float).reshape(-1, 2)
    if len(path_xy):
        ax.plot(path_xy[:, 0], path_xy[:, 1], color=ROBOT_COLOUR, linewidth=1.5, zorder=3)
        handles.append(Line2D([], [], color=ROBOT_COLOUR, linewidth=1.5, label="network driving"))
        ax.plot(*path_xy[0], marker="o", color=ROBOT_COLOUR, zorder=5)
        handles.append(Line2D([], [], marker="o", linestyle="none", color=ROBOT_COLOUR, label="start"))
        stretches = _spans(np.asarray(handover, dtype=bool)) if handover is not None else []
        for first, stop in stretches:
            # From the point before, so the stretch joins the path where control changed hands.
            part = path_xy[max(first - 1, 0) : stop]
            ax.plot(
                part[:, 0], part[:, 1], color=PERSON_COLOUR, linewidth=3.5, alpha=0.85, zorder=4, solid_capstyle="round"
            )
            # A person who did not move leaves no line: the square still shows where they took over.
            ax.plot(*path_xy[first], marker="s", markersize=11, color=PERSON_COLOUR, alpha=0.85, zorder=4)
        if stretches:
            handles.append(
                Line2D(
                    [],
                    [],
                    color=PERSON_COLOUR,
                    linewidth=3.5,
                    marker="s",
                    markersize=8,
                    label=f"person driving after a hand-over ({len(stretches)}x)",
                )
            )
    for x, y in alerts_xy:
        ax.plot(x, y, marker="X", markersize=8, color=ALERT_COLOUR, markeredgecolor="white", zorder=6)
    if alerts_xy:
        handles.append(
            Line2D(
                [],
                [],
                marker="X",
                markersize=8,
                color=ALERT_COLOUR,
                markeredgecolor="white",
                linestyle="none",
                label=f"monitor alert ({len(alerts_xy)})",
            )
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title, fontsize=10)
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    return fig


def plot_run(
    path_xy: np.ndarray,
    alerts_xy: list,
    out_png: str | Path,
    *,
    title: str,
    world=None,
    ideal_path=None,
    handover: np.ndarray | None = None,
) -> Path:
    """``run_figure`` as a PNG at ``out_png``."""
    return save_png(
        run_figure(path_xy, alerts_xy, title=title, world=world, ideal_path=ideal_path, handover=handover),
        Path(out_png),
    )


def plot_run_result(result, out_png: str | Path, duration_s: float) -> Path:
    """The figure of one policy run (a ``scoutd.jobs.policy_run.RunResult``): the true pose in
    simulation, else odometry, with its alerts, the task's ideal path and the hand-over marked."""
    trace, task = result.trace, result.task
    world = None
    if result.world_name is not None:
        from sim_backend.world import World

        world = World.load(result.world_name)
    truth = [p for p in trace.truth if p is not None]
    by_truth = bool(truth) and len(truth) == len(trace.t)
    xy = np.asarray(truth if by_truth else trace.odometry)[:, :2] if trace.t else np.zeros((0, 2))
    alerts_xy = [(a["true_pose"] or a["odometry"])[:2] for a in trace.alerts if (a["true_pose"] or a["odometry"])]
    ideal = world.task(task).ideal_path if world is not None and task in world.tasks else None
    where = f"world {result.world_name}" if result.simulated else result.robot
    pose_kind = "true pose" if by_truth else "odometry"
    return plot_run(
        xy,
        alerts_xy,
        out_png,
        world=world,
        ideal_path=ideal,
        handover=np.asarray(trace.by_person, dtype=bool),
        title=f"{Path(result.model).name} on {where}, {duration_s:g} s ({pose_kind})",
    )


def comparison_figure(runs: dict[str, list[RunPath]], *, title: str, world=None, ideal_path=None) -> Figure:
    """One panel per training set (e.g. unfiltered / filtered / hand-filtered), every run
    overlaid, coloured by demonstration set; failed and colliding runs marked at their end."""
    fig, axes = new_figure((13, 3.3 * len(runs) + 0.6), height_ratios=(1.0,) * len(runs))
    demo_sets = sorted({r.demo_set for paths in runs.values() for r in paths})
    palette = colormaps["tab10"]
    colour = {s: palette(i % 10) for i, s in enumerate(demo_sets)}
    seeds = sorted({r.seed for paths in runs.values() for r in paths})
    handles: list = []
    for ax, (name, paths) in zip(axes, runs.items(), strict=True):
        handles = _walls(ax, world) + _ideal(ax, ideal_path)
        for run in paths:
            xy = np.asarray(run.xy, dtype=float).reshape(-1, 2)
            if not len(xy):
                continue
            ax.plot(xy[:, 0], xy[:, 1], linewidth=1, alpha=0.8, color=colour[run.demo_set], zorder=3)
            if run.failed:
                ax.plot(*xy[-1], marker="x", markersize=9, markeredgewidth=2, color=ALERT_COLOUR, zorder=5)
            if run.collisions:
                ax.plot(*xy[-1], marker="^", markersize=8, color="black", fillstyle="none", zorder=5)
        failed = sum(r.failed for r in paths)
        ax.set_title(f"{name}: {len(paths)} runs, {failed} failed", fontsize=10)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_ylabel("y (m)")
    axes[-1].set_xlabel("x (m)")
    handles += [Line2D([], [], color=colour[s], label=f"demonstration set {chr(ord('A') + s)}") for s in demo_sets]
    handles.append(Line2D([], [], linestyle="none", label=f"one line per seed ({len(seeds)} seeds)"))
    every = [r for paths in runs.values() for r in paths]
    if any(r.failed for r in every):
        handles.append(
            Line2D(
                [],
                [],
                marker="x",
                markersize=9,
                markeredgewidth=2,
                linestyle="none",
                color=ALERT_COLOUR,
                label="failed (no forward progress), at its end",
            )
        )
    if any(r.collisions for r in every):
        handles.append(
            Line2D(
                [],
                [],
                marker="^",
                markersize=8,
                linestyle="none",
                color="black",
                fillstyle="none",
                label="had a collision (marked at its end)",
            )
        )
    fig.suptitle(f"{title}: trajectories of every trained network", fontsize=11)
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    return fig


def plot_comparison(
    runs: dict[str, list[RunPath]], out_png: str | Path, *, title: str, world=None, ideal_path=None
) -> Path:
    """``comparison_figure`` as a PNG at ``out_png``."""
    return save_png(comparison_figure(runs, title=title, world=world, ideal_path=ideal_path), Path(out_png))
