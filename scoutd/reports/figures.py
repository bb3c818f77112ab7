"""What every figure of ours shares: a private Figure on the Agg canvas, laid out so titles
and labels fit, saved as PNG.

Owns: ``new_figure`` and ``save_png``. Must never: use pyplot (its global state is not
thread-safe and may pick a GUI backend) or decide what a figure shows.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

#: Enough for axis text at 7-8 pt to stay legible when the PNG is viewed at full size.
PNG_DPI = 110


def new_figure(size_in: tuple[float, float], height_ratios: tuple[float, ...] | None = None):
    """A Figure with constrained layout (titles, tick labels and legends kept inside) and
    either one axes or, given ``height_ratios``, a column of them: ``(fig, axes)``."""
    fig = Figure(figsize=size_in, layout="constrained")
    FigureCanvasAgg(fig)
    if height_ratios is None:
        return fig, fig.add_subplot()
    return fig, list(fig.subplots(len(height_ratios), 1, height_ratios=list(height_ratios), squeeze=False)[:, 0])


def save_png(fig: Figure, path: Path) -> Path:
    """Write ``fig`` to ``path`` (its folder created if missing) and return ``path``."""
    if not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=PNG_DPI)
    return path
