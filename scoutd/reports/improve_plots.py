"""The improve experiment's figure: one round's run in the changed world, with its alerts, the
person's interventions and the changed region marked.

Owns: that figure (built on ``run_plots.run_figure``, the changed stretches of the ideal path
drawn as a band under it). Must never: compute metrics, alerts or the region itself.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.lines import Line2D

from scoutd.reports.figures import save_png
from scoutd.reports.run_plots import run_figure

REGION_COLOUR = "gold"


def plot_round(trace, region, out_png: str | Path, *, title: str) -> Path:
    """``trace``: the round's run (``policy_run.Trace``, true poses); ``region``: the
    ``ChangedRegion`` of its world. Saved as PNG at ``out_png``."""
    xy = np.asarray([p[:2] for p in trace.truth], dtype=float).reshape(-1, 2)
    alerts_xy = [a["true_pose"][:2] for a in trace.alerts if a["true_pose"]]
    fig = run_figure(
        xy,
        alerts_xy,
        title=title,
        world=region.world,
        ideal_path=region.world.task(region.task).ideal_path,
        handover=np.asarray(trace.by_person, dtype=bool),
    )
    ax = fig.axes[0]
    for stretch in region.stretches():
        ax.plot(
            stretch[:, 0], stretch[:, 1], color=REGION_COLOUR, linewidth=14, alpha=0.35, zorder=0, solid_capstyle="butt"
        )
    legend = ax.get_legend()
    handles = list(legend.legend_handles) if legend is not None else []
    handles.append(Line2D([], [], color=REGION_COLOUR, linewidth=8, alpha=0.35, label="changed region (ideal path)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, borderaxespad=0.0)
    return save_png(fig, Path(out_png))
