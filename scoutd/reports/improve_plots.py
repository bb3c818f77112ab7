"""The improve experiment's figure: one round's runs in the changed world, with their alerts,
contacts, the person's interventions and the changed region marked.

Owns: that figure (built on ``run_plots.run_figure`` for the round's first run, the others
drawn thinner over it, the changed stretches of the ideal path as a band under them). Must
never: compute metrics, alerts or the region itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from scoutd.reports.figures import save_png
from scoutd.reports.run_plots import ALERT_COLOUR, PERSON_COLOUR, ROBOT_COLOUR, run_figure

REGION_COLOUR = "gold"


CONTACT_COLOUR = "black"


#: A step longer than this between two states is the person lifting the robot, not driving:
#: the line is broken there (a Scout covers about 0.03 m in a 0.1 s step).
LIFT_JUMP_M = 0.2


def _path_and_alerts(trace) -> tuple[np.ndarray, list, np.ndarray]:
    xy = np.asarray([p[:2] for p in trace.truth], dtype=float).reshape(-1, 2)
    jumps = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > LIFT_JUMP_M) + 1
    xy[jumps] = np.nan
    alerts_xy = [a["true_pose"][:2] for a in trace.alerts if a["true_pose"]]
    return xy, alerts_xy, np.asarray(trace.by_person, dtype=bool)


def _mark_contacts(ax, traces) -> int:
    """A star where each run's bumper was pressed (the person lifted the robot clear from there)."""
    count = 0
    for trace in traces:
        xy = np.asarray([p[:2] for p in trace.truth], dtype=float).reshape(-1, 2)
        for x, y in xy[trace.presses()]:
            ax.plot(x, y, marker="*", markersize=13, color=CONTACT_COLOUR, markeredgecolor="white", zorder=7)
            count += 1
    return count


def plot_round(traces: list, region, out_png: str | Path, *, title: str) -> Path:
    """``traces``: the round's runs (``policy_run.Trace``, true poses), the first drawn in
    full; ``region``: the ``ChangedRegion`` of their world. Saved as PNG at ``out_png``."""
    xy, alerts_xy, by_person = _path_and_alerts(traces[0])
    fig = run_figure(
        xy,
        alerts_xy,
        title=title,
        world=region.world,
        ideal_path=region.world.task(region.task).ideal_path,
        handover=by_person,
    )
    ax = fig.axes[0]
    for stretch in region.stretches():
        ax.plot(
            stretch[:, 0], stretch[:, 1], color=REGION_COLOUR, linewidth=14, alpha=0.35, zorder=0, solid_capstyle="butt"
        )
    for trace in traces[1:]:
        xy, alerts_xy, by_person = _path_and_alerts(trace)
        ax.plot(xy[:, 0], xy[:, 1], color=ROBOT_COLOUR, linewidth=0.8, alpha=0.5, zorder=3)
        person = np.where(by_person[:, None], xy, np.nan)
        ax.plot(person[:, 0], person[:, 1], color=PERSON_COLOUR, linewidth=2.0, alpha=0.6, zorder=4)
        for x, y in alerts_xy:
            ax.plot(x, y, marker="X", markersize=7, color=ALERT_COLOUR, markeredgecolor="white", alpha=0.8, zorder=6)
    contacts = _mark_contacts(ax, traces)
    legend = ax.get_legend()
    # run_figure names the first run's alerts; the marks are every run's, so the legend counts them all.
    handles = [
        h
        for h in (legend.legend_handles if legend is not None else [])
        if h is not None and not str(h.get_label()).startswith("monitor alert")
    ]
    alerts = sum(len(_path_and_alerts(trace)[1]) for trace in traces)
    if alerts:
        handles.append(
            Line2D(
                [],
                [],
                marker="X",
                markersize=8,
                linestyle="none",
                color=ALERT_COLOUR,
                markeredgecolor="white",
                label=f"monitor alert ({alerts} in {len(traces)} run{'s' if len(traces) > 1 else ''})",
            )
        )
    if contacts:
        handles.append(
            Line2D([], [], marker="*", markersize=11, linestyle="none", color=CONTACT_COLOUR, label="contact (bumper)")
        )
    if len(traces) > 1:
        handles.append(
            Line2D([], [], color=ROBOT_COLOUR, linewidth=0.8, alpha=0.5, label=f"the other {len(traces) - 1} run(s)")
        )
    handles.append(Line2D([], [], color=REGION_COLOUR, linewidth=8, alpha=0.35, label="changed region (ideal path)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    return save_png(fig, Path(out_png))
