"""The demonstrator sweep's figure: per way of demonstrating, the mean vector difference of the
unfiltered, filtered and hand-filtered networks (with the filtered/hand-filtered ratio and any
failures or collisions written over them), and below it the filter's precision and recall with
the share of time the person spent repositioning.

Owns: that figure (``sweep_figure`` builds it, ``plot_sweep`` saves it as PNG). Must never:
compute a metric, a ratio or a goal (the rows' summaries carry them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from scoutd.reports.figures import new_figure, save_png

#: Training set -> (legend, colour), in the order the bars stand.
BARS = {
    "none": ("unfiltered", "tab:grey"),
    "auto": ("filtered", "tab:blue"),
    "truth": ("hand filtered", "tab:green"),
}
SHARE_COLOUR = "tab:orange"


def sweep_figure(rows: list[dict], *, title: str) -> Figure:
    """``rows``: ``scoutd.jobs.experiment.sweep_row_summary`` of each row, in the sweep's order."""
    fig, (top, bottom) = new_figure((max(7.5, 1.05 * len(rows) + 2.0), 6.6), height_ratios=(3.0, 2.0))
    x = np.arange(len(rows))
    width = 0.27
    for offset, (sel, (label, colour)) in zip((-width, 0.0, width), BARS.items(), strict=True):
        top.bar(x + offset, [r["mvd"][sel] for r in rows], width, label=label, color=colour)
    for i, r in enumerate(rows):
        peak = np.nanmax([r["mvd"][sel] for sel in BARS] + [0.0])
        notes = [f"f/h {r['filtered_vs_hand_filtered']:.2f}", f"f/u {r['filtered_vs_unfiltered']:.2f}"]
        if any(r["failures"].values()) or any(r["collisions"].values()):
            notes.append("F " + "/".join(str(r["failures"][s]) for s in BARS))
            notes.append("C " + "/".join(str(r["collisions"][s]) for s in BARS))
        colour = "black" if r["met"] else "tab:red"
        top.annotate(
            "\n".join(notes),
            (i, peak),
            xytext=(0, 3),
            textcoords="offset points",
            ha="center",
            va="bottom",
            fontsize=7,
            color=colour,
        )
    top.set_ylabel("mean vector difference")
    top.set_title(
        f"{title}: f/h filtered / hand-filtered, f/u filtered / unfiltered (red: a goal of the row not met; "
        "F, C: failures, collisions unf./filt./hand)",
        fontsize=8,
    )
    top.set_xticks(x, [""] * len(rows))
    top.margins(y=0.25)
    top.legend(fontsize=7, loc="upper left")

    bottom.bar(
        x,
        [r["measured_share"] for r in rows],
        0.5,
        color=SHARE_COLOUR,
        alpha=0.45,
        label="repositioning share (measured)",
    )
    asked = [(i, r["aimed_share"]) for i, r in enumerate(rows) if r["aimed_share"] is not None]
    if asked:
        bottom.scatter(*zip(*asked, strict=True), marker="_", s=300, color=SHARE_COLOUR, label="share asked")
    bottom.plot(x, [r["precision"] for r in rows], "o-", color="tab:purple", label="filter precision")
    bottom.plot(x, [r["recall"] for r in rows], "s-", color="tab:cyan", label="filter recall")
    bottom.set_ylim(0.0, 1.05)
    bottom.set_ylabel("fraction")
    bottom.set_xticks(x, [r["row"] for r in rows], rotation=25, ha="right", fontsize=8)
    bottom.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return fig


def plot_sweep(rows: list[dict], out_png: str | Path, *, title: str) -> Path:
    """``sweep_figure`` as a PNG at ``out_png``."""
    return save_png(sweep_figure(rows, title=title), Path(out_png))
