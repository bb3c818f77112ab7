"""Pictures of a demonstration: the path driven, the sonar ring over time, the commands sent.

Owns: ``demo_figure`` and ``plot_demo``, one PNG per call, drawn with matplotlib's Agg canvas on a private Figure.
Must never: use pyplot (its global state is not thread-safe and may pick a GUI backend),
open a window, or change the data it is given.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from scoutd.learning.dataset import DemoArrays
from scoutd.runtime.recording import load_demo_arrays


def plot_demo(path_or_arrays: str | os.PathLike | DemoArrays, out_png: str | os.PathLike) -> Path:
    """Draw a recording (or ``DemoArrays``) to ``out_png`` and return its path (see ``demo_figure``)."""
    out_png = Path(out_png)
    demo_figure(path_or_arrays).savefig(out_png, format="png")
    return out_png


def demo_figure(path_or_arrays: str | os.PathLike | DemoArrays) -> Figure:
    """The figure of a recording (or ``DemoArrays``).

    Trajectory: odometry, and the true path when the recording has one; repositioning steps
    are drawn in another colour when labels exist. Then all sonar ranges and both wheel
    commands against time, the repositioning stretches shaded.
    """
    demo = path_or_arrays if isinstance(path_or_arrays, DemoArrays) else load_demo_arrays([path_or_arrays])
    odometry, true_path = _paths(demo)

    figure = Figure(figsize=(11, 8), dpi=100)
    FigureCanvasAgg(figure)
    grid = figure.add_gridspec(2, 2, width_ratios=(1, 1.4))
    trajectory = figure.add_subplot(grid[:, 0])
    sonar = figure.add_subplot(grid[0, 1])
    commands = figure.add_subplot(grid[1, 1], sharex=sonar)

    for number, (_, steps) in enumerate(demo.episode_slices()):
        first = number == 0
        if odometry is not None:
            trajectory.plot(
                odometry[steps, 0],
                odometry[steps, 1],
                color="tab:blue",
                lw=1,
                label="odometry (zeroed at each episode start)" if first else None,
            )
        if true_path is not None:
            trajectory.plot(
                true_path[steps, 0], true_path[steps, 1], color="tab:green", lw=1, label="true path" if first else None
            )
        if demo.label is not None:
            shown = true_path if true_path is not None else odometry
            if shown is not None:
                moving = demo.label[steps]
                trajectory.scatter(
                    shown[steps][moving, 0],
                    shown[steps][moving, 1],
                    s=6,
                    color="tab:red",
                    zorder=3,
                    label="repositioning (ground truth)" if first else None,
                )
    trajectory.set_title("Trajectory")
    trajectory.set_xlabel("x (m)")
    trajectory.set_ylabel("y (m)")
    trajectory.set_aspect("equal", adjustable="datalim")
    if odometry is None and true_path is None:
        trajectory.text(0.5, 0.5, "no pose recorded", ha="center", transform=trajectory.transAxes)
    else:
        trajectory.legend(loc="best", fontsize="small")

    sonar_count = demo.sonar_in.shape[1]
    palette = colormaps["viridis"].resampled(sonar_count)
    for _, steps in demo.episode_slices():
        for index in range(sonar_count):
            sonar.plot(demo.t[steps], demo.sonar_in[steps, index], lw=0.6, color=palette(index))
    # One colour bar for the sonar index instead of sixteen legend entries.
    index_scale = ScalarMappable(norm=Normalize(-0.5, sonar_count - 0.5), cmap=palette)
    figure.colorbar(index_scale, ax=sonar, label="sonar index")
    sonar.set_ylabel("range (in; 255 = no echo)")
    sonar.set_xlabel("t (s)")
    sonar.set_title("Sonar ranges")

    commands.plot(demo.t, demo.cmd[:, 0], lw=1, label="right")
    commands.plot(demo.t, demo.cmd[:, 1], lw=1, label="left")
    if demo.label is not None:
        _shade(commands, demo.t, demo.label)
    commands.set_xlabel("t (s)")
    commands.set_ylabel("wheel command (0.1 in/s)")
    commands.set_title("Wheel commands sent")
    # Beneath the panel: inside, it would cover the command peaks it explains.
    commands.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=3, fontsize="small", frameon=False)

    figure.suptitle(demo.source or "demonstration", fontsize="small")
    figure.tight_layout()
    return figure


def _paths(demo: DemoArrays) -> tuple[np.ndarray | None, np.ndarray | None]:
    source = demo.meta.get("pose_source")
    odometry = demo.meta.get("odometry_pose")
    if source == "true":
        return odometry, demo.pose
    if source == "odometry" or odometry is not None:
        return (odometry if odometry is not None else demo.pose), None
    # Arrays built elsewhere: their pose is the best path known, whatever it came from.
    return None, demo.pose


def _shade(axes, t: np.ndarray, label: np.ndarray) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], label.astype(np.int8), [0]))))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        axes.axvspan(
            t[start],
            t[stop - 1],
            color="tab:red",
            alpha=0.15,
            lw=0,
            label="repositioning (ground truth)" if start == edges[0] else None,
        )
