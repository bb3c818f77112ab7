"""Bench: quality of the characteristic-vector filter on simulated demonstrations.

Owns: scoring the filter's dropped steps against the demonstrator's ground-truth
labels (precision and recall, mean and worst over seeds, kept fraction) for both demonstrator
styles with the defaults (--view auto: the two-pass "refined" rule on the nearest-echo form of
the chosen view, key sensor from the single beams, each drop reaching back to the turn command's
onset, seen over two steps, and dropping a drive-out an episode's end cut off), the same with
the one-step onset and no drop to the end (``onset_steps`` 1, ``onset_to_end`` false, the
default before), the same with the onset limit from every steady step (``onset_reference``
"steady"), the same without that reach (``onset_s`` 0), the one-pass
"hysteresis" default before it,
the paper's plain threshold (likewise, and on the paper's single-beam view), the defaults before
the nearest-echo views, the nearest-echo view
given with its own key choice, tolerance 0 and the former defaults, and measuring how far the errors sit
from a label boundary. Prints the figures and writes bench/results/filter_quality.json. Must never: tune
anything (the defaults were chosen on seeds 1-6 of both persons; this reports on seeds 7-12
by default) or assert a quality. Recording is
bench/_sessions.py's.

    .venv/bin/python bench/filter_quality.py                 # seeds 7-12, ~1-2 min
    .venv/bin/python bench/filter_quality.py --sessions all --seeds 1-6 --keep /tmp/demos
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from bench._sessions import SessionJob, record_all  # noqa: E402  (bench scripts run from a checkout)

#: (name, task, world, view, single-beam view): the shipped world of each task, plus wall
#: following along the hallway's left wall (a second wall on the right, so the right-hand
#: sonars echo too). The view is the one --view auto filters in; the single-beam view is the
#: paper's, scored with the paper's rule and with the defaults before the nearest-echo views.
SESSIONS = (
    ("wall-follow-left/straight-wall", "wall-follow-left", "straight-wall", "nearest", "raw"),
    ("midline/hallway", "midline", "hallway", "opposite", "pairs"),
    ("wall-follow-left/hallway", "wall-follow-left", "hallway", "nearest", "raw"),
)
#: The defaults before the nearest-echo views (single beams, 4 s slope window, release 0.75 sigma).
SINGLE_BEAM_DEFAULTS = {"method": "hysteresis", "slope_window_s": 4.0, "release_k": 0.75}
DEFAULT_SESSIONS = "wall-follow-left/straight-wall,midline/hallway"
EPISODES = 3
EPISODE_TIME_S = 60.0
#: The defaults before they were chosen on simulator recordings (tuned on synthetic data).
FORMER_DEFAULTS = {"key_mode": "relative", "smooth_window": 5, "slope_window": 11, "tolerance_k": 3.0}
BOUNDARY_S = (0.5, 1.0, 2.0)


def parse_seeds(text: str) -> list[int]:
    seeds: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        seeds.extend(range(int(low), int(high or low) + 1))
    return seeds


def boundary_distance_s(label: np.ndarray, t: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """Per step: seconds to the nearest change of label within its episode (inf if none)."""
    out = np.full(label.shape, np.inf)
    for e in np.unique(episode):
        idx = np.flatnonzero(episode == e)
        lab = label[idx].astype(np.int8)
        change = np.flatnonzero(np.diff(lab) != 0)
        if change.size == 0:
            continue
        edges = (t[idx][change] + t[idx][change + 1]) / 2.0
        out[idx] = np.min(np.abs(t[idx][:, None] - edges[None, :]), axis=1)
    return out


def steady_steps(demo, view: str) -> np.ndarray:
    """Steps holding the task: not labelled, and the default slope within its tolerance."""
    from scoutd.learning.selection import select

    reference = select(demo, view=view, method="paper")
    return ~demo.label & (np.abs(reference.slope) <= reference.tolerance)


def score(demos, view: str, **overrides) -> dict:
    from scoutd.learning.selection import select

    per_seed = []
    for seed, demo in demos:
        result = select(demo, view=view, **overrides)
        steady = steady_steps(demo, view)
        per_seed.append(
            {
                "seed": seed,
                "precision": result.scores["precision"],
                "recall": result.scores["recall"],
                "kept_fraction": result.kept_fraction,
                "tolerance": result.tolerance,
                "steady_dropped_fraction": float(np.mean(~result.keep[steady])),
                "key_sensors": result.key_names,
                "slope_window_steps": result.params["slope_window"],
            }
        )
    summary = {}
    for name in ("precision", "recall", "kept_fraction", "steady_dropped_fraction", "tolerance"):
        values = [s[name] for s in per_seed]
        summary[name] = {
            "mean": float(np.mean(values)),
            "worst": float(min(values) if name in ("precision", "recall") else max(values)),
        }
    return {"summary": summary, "per_seed": per_seed}


def error_anatomy(demos, view: str) -> dict:
    """Where the default filter's errors sit: how many lie within a few seconds of a label edge."""
    from scoutd.learning.selection import select

    false_drop, miss = [], []
    for _, demo in demos:
        result = select(demo, view=view)
        near = boundary_distance_s(demo.label, demo.t, demo.episode)
        dropped = ~result.keep
        false_drop.append(near[dropped & ~demo.label])
        miss.append(near[~dropped & demo.label])
    false_drop, miss = np.concatenate(false_drop), np.concatenate(miss)
    phases = [np.diff(np.flatnonzero(np.diff(np.r_[0, demo.label.astype(np.int8), 0]) != 0))[::2] for _, demo in demos]
    step_s = float(np.median(np.diff(demos[0][1].t)))
    return {
        "false_drops": int(false_drop.size),
        "misses": int(miss.size),
        **{f"false_drops_within_{b}s": float(np.mean(false_drop <= b)) if false_drop.size else 0.0 for b in BOUNDARY_S},
        **{f"misses_within_{b}s": float(np.mean(miss <= b)) if miss.size else 0.0 for b in BOUNDARY_S},
        "repositioning_phase_median_s": float(np.median(np.concatenate(phases)) * step_s),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="7-12", help="seeds, e.g. 7-12 or 1,3,5 (default 7-12: held out)")
    parser.add_argument(
        "--sessions", default=DEFAULT_SESSIONS, help=f"comma list of session names, or all (default {DEFAULT_SESSIONS})"
    )
    parser.add_argument(
        "--styles",
        default="brisk,deliberate",
        help="demonstrator styles (sim_backend.demonstrators.DEMONSTRATOR_STYLES; default brisk,deliberate)",
    )
    parser.add_argument("--keep", default=None, help="folder to keep (and reuse) the recordings in")
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    sessions = [s for s in SESSIONS if args.sessions == "all" or s[0] in args.sessions.split(",")]

    from scoutd.runtime.recording import load_demo_arrays

    styles = args.styles.split(",")
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="filter-quality-") as scratch:
        root = Path(args.keep or scratch)
        jobs = [
            SessionJob(task, world, seed, style, EPISODES, EPISODE_TIME_S, str(root / f"{task}_{world}_{style}_{seed}"))
            for style in styles
            for _, task, world, _, _ in sessions
            for seed in seeds
        ]
        files = {(j.task, j.world, j.style, j.seed): path for j, path in zip(jobs, record_all(jobs), strict=True)}
        record_s = time.perf_counter() - began
        figures = {
            "seeds": seeds,
            "episodes": EPISODES,
            "episode_time_s": EPISODE_TIME_S,
            "record_s": record_s,
            "tasks": {},
        }
        for style in styles:
            for name, task, world, view, beam_view in sessions:
                demos = [(seed, load_demo_arrays([files[(task, world, style, seed)]])) for seed in seeds]
                figures["tasks"][f"{name} [{style}]"] = {
                    "view": view,
                    "single_beam_view": beam_view,
                    "style": style,
                    "labelled_fraction": float(np.mean([d.label.mean() for _, d in demos])),
                    "default": score(demos, "auto"),
                    "onset_one_step": score(demos, "auto", onset_steps=1, onset_to_end=False),
                    "onset_steady": score(demos, "auto", onset_reference="steady"),
                    "onset_off": score(demos, "auto", onset_s=0.0),
                    "hysteresis": score(demos, "auto", method="hysteresis"),
                    "paper": score(demos, "auto", method="paper"),
                    "paper_single_beam": score(demos, beam_view, **{**SINGLE_BEAM_DEFAULTS, "method": "paper"}),
                    "single_beam_defaults": score(demos, beam_view, **SINGLE_BEAM_DEFAULTS),
                    "tolerance_0": score(demos, view, tolerance=0.0, method="paper"),
                    "former_defaults": score(demos, beam_view, method="paper", **FORMER_DEFAULTS),
                    "view_given": score(demos, view),
                    "errors": error_anatomy(demos, "auto"),
                }
    figures["total_s"] = time.perf_counter() - began

    print(
        f"filter quality on seeds {args.seeds} ({EPISODES} x {EPISODE_TIME_S:g} s each), "
        f"recorded in {record_s:.0f} s, total {figures['total_s']:.0f} s"
    )
    for name, task_figures in figures["tasks"].items():
        print(f"\n{name} (view {task_figures['view']}, {task_figures['labelled_fraction']:.0%} labelled repositioning)")
        for setting in (
            "default",
            "onset_one_step",
            "onset_steady",
            "onset_off",
            "hysteresis",
            "paper",
            "paper_single_beam",
            "single_beam_defaults",
            "view_given",
            "tolerance_0",
            "former_defaults",
        ):
            s = task_figures[setting]["summary"]
            print(
                f"  {setting:20s} precision {s['precision']['mean']:.3f} (worst {s['precision']['worst']:.3f})"
                f"  recall {s['recall']['mean']:.3f} (worst {s['recall']['worst']:.3f})"
                f"  kept {s['kept_fraction']['mean']:.1%}  steady dropped {s['steady_dropped_fraction']['mean']:.1%}"
                f"  tolerance {s['tolerance']['mean']:.2f}/s"
            )
        e = task_figures["errors"]
        print(
            f"  default errors: {e['false_drops']} false drops ({e['false_drops_within_1.0s']:.0%} within 1 s of a "
            f"label edge), {e['misses']} misses ({e['misses_within_1.0s']:.0%} within 1 s); median "
            f"repositioning {e['repositioning_phase_median_s']:.1f} s"
        )
    print(f"\nwrote {write_result('filter_quality', figures)}")


if __name__ == "__main__":
    main()
