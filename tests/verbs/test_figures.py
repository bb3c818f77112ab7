"""The figures people read: every series visible, everything named in a legend, titles inside
the figure, the hand-over stretch drawn apart, one run plot per run."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
from matplotlib.collections import PathCollection
from matplotlib.colors import to_rgba

from scoutd.learning.selection import select
from scoutd.reports.filter_plots import deviation_figure, selection_figure
from scoutd.reports.run_plots import (
    ALERT_COLOUR,
    PERSON_COLOUR,
    RunPath,
    comparison_figure,
    run_figure,
)
from scoutd.runtime.recording import load_demo_arrays
from sim_backend.world import World


def _legend_labels(legend) -> set[str]:
    return {t.get_text() for t in legend.get_texts()}


def _inside_figure(fig, artist) -> bool:
    renderer = fig.canvas.get_renderer()
    box, page = artist.get_window_extent(renderer), fig.bbox
    return box.x0 >= page.x0 - 0.5 and box.x1 <= page.x1 + 0.5 and box.y0 >= page.y0 - 0.5 and box.y1 <= page.y1 + 0.5


def test_figure_2_title_fits_and_zero_deviation_sensors_are_drawn_and_named(wall_demo):
    result = select(load_demo_arrays([wall_demo]))
    deviations = np.asarray(result.deviations, dtype=float).copy()
    zero = next(i for i in range(deviations.size) if i not in result.key_indices)
    deviations[zero] = 0.0
    fig = deviation_figure(replace(result, deviations=deviations))
    fig.canvas.draw()
    ax = fig.axes[0]
    assert _inside_figure(fig, ax.title) and ax.title.get_text()
    labels = _legend_labels(ax.get_legend())
    assert {"key sensor", "zero deviation"} <= labels and any(label.startswith("key-sensor cut") for label in labels)
    markers = [c for c in ax.collections if isinstance(c, PathCollection) and c.get_label() == "zero deviation"]
    assert markers, "no marker drawn for the zero-deviation sensors"
    drawn_at = set(np.rint(markers[0].get_offsets()[:, 0]).astype(int).tolist())
    assert zero in drawn_at and drawn_at == set(np.flatnonzero(deviations == 0.0).tolist())
    # Key sensors are named in bold green on the axis, not only by the bar colour.
    ticks = ax.get_xticklabels()
    assert all(ticks[i].get_fontweight() == "bold" for i in result.key_indices)
    assert ax.get_ylabel().startswith("standard deviation (in")


def test_figure_3_draws_every_series_above_what_could_hide_it(wall_demo):
    demo = load_demo_arrays([wall_demo])
    result = select(demo)
    fig = selection_figure(demo, result)
    fig.canvas.draw()
    path_ax, distance_ax, slope_ax = fig.axes[:3]
    assert {"kept", "dropped (moving away)", "ground truth: repositioning", "path"} <= _legend_labels(
        path_ax.get_legend()
    )
    scatters = {c.get_label(): c for c in path_ax.collections}
    truth = scatters["ground truth: repositioning"]
    dropped = [
        c
        for c in path_ax.collections
        if c.get_offsets().shape[0] and np.allclose(c.get_facecolor()[0], to_rgba("black"))
    ]
    assert dropped and all(c.get_zorder() > truth.get_zorder() for c in dropped)
    assert truth.get_alpha() is not None and truth.get_alpha() < 0.5  # the dots show through the rings

    assert {
        "distance to characteristic vector",
        "smoothed",
        "dropped",
        "ground truth: repositioning",
    } <= _legend_labels(distance_ax.get_legend())
    raw = next(line for line in distance_ax.get_lines() if line.get_label() == "distance to characteristic vector")
    shading = [p for p in distance_ax.patches]
    assert shading and raw.get_zorder() > max(p.get_zorder() for p in shading)
    assert raw.get_alpha() in (None, 1.0)
    smoothed = next(line for line in distance_ax.get_lines() if line.get_label() == "smoothed")
    assert raw.get_zorder() > smoothed.get_zorder() and smoothed.get_linewidth() > raw.get_linewidth()
    slope_labels = _legend_labels(slope_ax.get_legend())
    assert "slope of smoothed distance" in slope_labels and any(label.startswith("tolerance") for label in slope_labels)
    for ax in (path_ax, distance_ax, slope_ax):
        assert _inside_figure(fig, ax.title)
    assert distance_ax.get_ylabel() == "distance (in)" and slope_ax.get_ylabel() == "slope (in/s)"


def test_experiment_trajectories_have_a_legend():
    world = World.load("straight-wall")
    xy = np.c_[np.linspace(0.5, 3.0, 50), np.full(50, -0.6)]
    runs = {
        "non-filtered": [RunPath(xy, 0, 0), RunPath(xy + 0.05, 1, 1, failed=True)],
        "filtered": [RunPath(xy, 0, 0, collisions=2), RunPath(xy, 1, 1)],
    }
    fig = comparison_figure(
        runs, title="wall-follow-left", world=world, ideal_path=world.task("wall-follow-left").ideal_path
    )
    fig.canvas.draw()
    assert fig.legends, "the trajectory figure has no legend"
    labels = _legend_labels(fig.legends[0])
    assert {"walls", "ideal path", "demonstration set A", "demonstration set B"} <= labels
    assert any("seed" in label for label in labels)
    assert any(label.startswith("failed") for label in labels) and any("collision" in label for label in labels)
    assert all(_inside_figure(fig, ax.title) for ax in fig.axes)


def test_run_figure_draws_the_hand_over_stretch_apart():
    xy = np.c_[np.linspace(0.0, 4.0, 40), np.zeros(40)]
    by_person = np.zeros(40, dtype=bool)
    by_person[20:30] = True
    fig = run_figure(xy, [(xy[19, 0], xy[19, 1])], title="m.pt on world wall-ends", handover=by_person)
    ax = fig.axes[0]
    person = [
        line
        for line in ax.get_lines()
        if np.allclose(to_rgba(line.get_color()), to_rgba(PERSON_COLOUR)) and len(line.get_xdata()) > 1
    ]
    assert len(person) == 1
    assert np.allclose(person[0].get_xdata(), xy[19:30, 0])  # joins the path where control changed hands
    labels = _legend_labels(ax.get_legend())
    assert "person driving after a hand-over (1x)" in labels and "monitor alert (1)" in labels
    assert "network driving" in labels
    # The alert is one mark where it came, not a line across the axes (which in the room's
    # loop read as walls).
    alert_lines = [line for line in ax.get_lines() if np.allclose(to_rgba(line.get_color()), to_rgba(ALERT_COLOUR))]
    assert [(list(line.get_xdata()), list(line.get_ydata())) for line in alert_lines] == [([xy[19, 0]], [xy[19, 1]])]
    # With no hand-over nothing is drawn or named for it.
    plain = run_figure(xy, [], title="m.pt", handover=np.zeros(40, dtype=bool)).axes[0]
    assert not any("hand-over" in label for label in _legend_labels(plain.get_legend()))


def test_two_runs_leave_two_plots(wall_model, run_cli, tmp_path):
    plots = []
    for _ in range(2):
        code, out, err = run_cli(
            "run",
            wall_model,
            "--sim",
            "--duration",
            "3",
            "--json",
            "--requests",
            tmp_path / "req.jsonl",
            "--plot",
            tmp_path / "fig",
        )
        assert code == 0, err
        plots.append(json.loads(out)["plot"])
    assert plots[0] != plots[1]
    assert sorted(p.name for p in (tmp_path / "fig").glob("*.png")) == sorted(p.split("/")[-1] for p in plots)
    assert all(name.split("/")[-1].startswith(f"run-{wall_model.stem}-") for name in plots)
    code, out, err = run_cli(
        "run", wall_model, "--sim", "--duration", "3", "--requests", tmp_path / "req.jsonl", "--plot", tmp_path / "fig"
    )
    assert code == 0, err
    printed = [line.split("plot: ", 1)[1] for line in out.splitlines() if "plot: " in line]
    assert len(printed) == 1 and printed[0] not in plots and len(list((tmp_path / "fig").glob("*.png"))) == 3


def test_demonstration_figure_names_every_axis_with_its_unit_and_the_shading(wall_demo):
    from scoutd.runtime.demo_plots import demo_figure

    fig = demo_figure(wall_demo)
    trajectory, sonar, commands = fig.axes[:3]
    assert (trajectory.get_xlabel(), trajectory.get_ylabel()) == ("x (m)", "y (m)")
    assert sonar.get_xlabel() == "t (s)" and "(in" in sonar.get_ylabel() and "255" in sonar.get_ylabel()
    assert commands.get_xlabel() == "t (s)" and "0.1 in/s" in commands.get_ylabel()
    assert "repositioning (ground truth)" in _legend_labels(commands.get_legend())
    assert any("zeroed" in label for label in _legend_labels(trajectory.get_legend()))
