"""Bench: how often ``--view auto`` picks the best view, and the key sensor of the full data.

Owns: for sessions of both tasks (wall-follow-left on straight-wall, midline on hallway) at
2 x 40 s, 3 x 60 s and 5 x 60 s of the scripted demonstrator over many seeds, scoring every
candidate view by the filter's F1 of dropped steps against the labels, counting how often
``select`` (``--view auto``: ``choose_view``'s pick, a small margin settled by filtering in
both leading candidates) picks the best one, beside ``choose_view``'s scores alone, and how
often its key sensor is the one chosen on the full data. Prints a table and writes
bench/results/view_choice.json. Must never: tune the chooser, or assert a figure. Recording is bench/_sessions.py's.

Sessions. Each seed is recorded once, 5 x 60 s (virtual time), and cached on disk (``--cache``,
default /tmp/superscout-view-choice). The 3 x 60 s session of a seed is its first three
episodes, and the 2 x 40 s session the first 40 s of its first two. Those are the
demonstrations a user recording that size would have made: the first three episodes of a
5 x 60 s recording are bit-identical to a 3 x 60 s recording of the same seed (checked on
seeds 1-2 of both tasks), and the person does not know when an episode will be cut.

Full data. The key sensor is compared with the one ``choose_view`` picks on all 5 x 60 s
sessions of that task and person pooled (every seed): the most settled answer the data can
give, and one that does not move with the seed being scored.

    .venv/bin/python bench/view_choice.py                      # seeds 1-20, brisk, ~10-15 min cold
    .venv/bin/python bench/view_choice.py --styles brisk,deliberate --seeds 1-20
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from bench._sessions import SessionJob, record_all  # noqa: E402  (bench scripts run from a checkout)
from bench.filter_quality import parse_seeds  # noqa: E402  (bench scripts run from a checkout)

#: (name, task, world) of the study.
TASKS = (
    ("wall-follow-left/straight-wall", "wall-follow-left", "straight-wall"),
    ("midline/hallway", "midline", "hallway"),
)
RECORDED_EPISODES = 5
RECORDED_EPISODE_S = 60.0
#: (name, episodes, seconds per episode): each a prefix of the recorded session.
SIZES = (("2x40", 2, 40.0), ("3x60", 3, 60.0), ("5x60", 5, 60.0))
GOAL_SIZE = "3x60"
GOAL = 0.95


def session_prefix(demo, episodes: int, episode_s: float):
    """The first ``episodes`` episodes of ``demo``, each cut to its first ``episode_s`` seconds."""
    keep = np.zeros(demo.steps, dtype=bool)
    for n, (_, part) in enumerate(demo.episode_slices()):
        if n >= episodes:
            break
        t = demo.t[part]
        keep[part] = t - t[0] < episode_s
    return demo.take(keep)


def f1_of(scores: dict) -> float:
    p, r = scores["precision"], scores["recall"]
    return 2.0 * p * r / (p + r) if p + r > 0 else 0.0


def score_session(demo) -> dict:
    """The auto choice on ``demo`` and the filter's F1 had auto chosen each candidate instead.

    Each candidate (raw, pairs, rates) is filtered as auto would filter it (``filter_form``: its
    arc form with the single-beam key sensor measured over its arc), so "best" is the best
    answer auto could have given. The single-beam views with their own key choice are scored
    too, to show what the arc forms are worth.
    """
    from scoutd.learning.selection import select
    from scoutd.learning.view_choice import choose_view, filter_form

    # auto's pick is select's: choose_view's, with a small margin settled by filtering in both
    choice = choose_view(demo)
    picked = select(demo).extra["view_choice"]
    f1 = {}
    for scored in choice.scores:
        view, key = filter_form(scored)
        f1[scored.view] = f1_of(select(demo, view=view, key_mode="named", key_sensor_names=(key,)).scores)
    single_beam = {view: f1_of(select(demo, view=view).scores) for view in f1}
    best = max(f1, key=f1.get)
    chosen = next(s for s in choice.scores if s.view == picked["scored_view"])
    return {
        "auto_view": picked["scored_view"],
        "filtered_view": picked["view"],
        "auto_key_sensor": picked["key_sensor"],
        "margin": choice.margin,
        "settled": bool(picked["separations"]),
        "scores_pick": choice.scored_view,
        "key_margin": chosen.key_margin,
        "warned": bool(picked["warning"]),
        "f1": f1,
        "single_beam_f1": single_beam,
        "best_view": best,
        "auto_is_best": picked["scored_view"] == best,
        "scores_pick_is_best": choice.scored_view == best,
        "f1_lost": f1[best] - f1[picked["scored_view"]],
    }


def summarise(rows: list[dict], full_key: str) -> dict:
    return {
        "sessions": len(rows),
        "auto_is_best": float(np.mean([r["auto_is_best"] for r in rows])),
        "scores_pick_is_best": float(np.mean([r["scores_pick_is_best"] for r in rows])),
        "settled": float(np.mean([r["settled"] for r in rows])),
        "key_is_full_data_key": float(np.mean([r["auto_key_sensor"] == full_key for r in rows])),
        "warned": float(np.mean([r["warned"] for r in rows])),
        "median_margin": float(np.median([r["margin"] for r in rows])),
        "median_key_margin": float(np.median([r["key_margin"] for r in rows])),
        "mean_f1_lost": float(np.mean([r["f1_lost"] for r in rows])),
        "mean_f1_auto": float(np.mean([r["f1"][r["auto_view"]] for r in rows])),
        "mean_f1_single_beam": float(np.mean([r["single_beam_f1"][r["auto_view"]] for r in rows])),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", default="1-20", help="seeds, e.g. 1-20 (default 1-20)")
    parser.add_argument(
        "--styles",
        default="brisk",
        help="demonstrator styles (sim_backend.demonstrators.DEMONSTRATOR_STYLES; default brisk)",
    )
    parser.add_argument(
        "--cache",
        default="/tmp/superscout-view-choice",
        help="folder the 5 x 60 s recordings are kept in and reused from",
    )
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    styles = args.styles.split(",")

    from scoutd.learning.dataset import DemoArrays
    from scoutd.learning.view_choice import choose_view
    from scoutd.runtime.recording import load_demo_arrays

    began = time.perf_counter()
    root = Path(args.cache)
    jobs = [
        SessionJob(
            task,
            world,
            seed,
            style,
            RECORDED_EPISODES,
            RECORDED_EPISODE_S,
            str(root / f"{task}_{world}_{style}_{seed}_{RECORDED_EPISODES}x{RECORDED_EPISODE_S:g}"),
        )
        for style in styles
        for _, task, world in TASKS
        for seed in seeds
    ]
    files = {(j.task, j.style, j.seed): path for j, path in zip(jobs, record_all(jobs), strict=True)}
    record_s = time.perf_counter() - began

    figures: dict = {
        "seeds": seeds,
        "sizes": [s[0] for s in SIZES],
        "goal": GOAL,
        "goal_size": GOAL_SIZE,
        "full_data": "all 5 x 60 s sessions of the task and person pooled",
        "record_s": record_s,
        "tasks": {},
    }
    for style in styles:
        for name, task, _ in TASKS:
            recorded = {seed: load_demo_arrays([files[(task, style, seed)]]) for seed in seeds}
            full = choose_view(DemoArrays.concatenate(list(recorded.values())))
            full_key = full.key_sensor
            entry: dict = {
                "style": style,
                "full_data_view": full.view,
                "full_data_key_sensor": full_key,
                "full_data_margin": full.margin,
                "sizes": {},
            }
            for size, episodes, episode_s in SIZES:
                rows = [
                    {"seed": seed, **score_session(session_prefix(demo, episodes, episode_s))}
                    for seed, demo in recorded.items()
                ]
                entry["sizes"][size] = {"summary": summarise(rows, full_key), "per_seed": rows}
            figures["tasks"][f"{name} [{style}]"] = entry
    figures["total_s"] = time.perf_counter() - began

    print(
        f"view choice on seeds {args.seeds}; recorded or reused in {record_s:.0f} s, total {figures['total_s']:.0f} s"
    )
    print(
        f"{'task [person]':42s} {'size':5s} {'n':>3s} {'auto=best':>9s} {'scores=best':>11s} {'settled':>7s} "
        f"{'key=full':>8s} {'warned':>6s} "
        f"{'margin':>6s} {'F1 auto':>7s} {'F1 lost':>7s} {'F1 beam':>7s}"
    )
    for name, entry in figures["tasks"].items():
        for size, data in entry["sizes"].items():
            s = data["summary"]
            print(
                f"{name:42s} {size:5s} {s['sessions']:3d} {s['auto_is_best']:9.0%} {s['scores_pick_is_best']:11.0%} "
                f"{s['settled']:7.0%} {s['key_is_full_data_key']:8.0%} "
                f"{s['warned']:6.0%} {s['median_margin']:6.2f} {s['mean_f1_auto']:7.3f} {s['mean_f1_lost']:7.3f} "
                f"{s['mean_f1_single_beam']:7.3f}"
            )
        print(
            f"{'':42s} full data: view {entry['full_data_view']}, key sensor {entry['full_data_key_sensor']}, "
            f"margin {entry['full_data_margin']:.2f}"
        )
    missed = [
        f"{name} ({what})"
        for name, entry in figures["tasks"].items()
        for what in ("auto_is_best", "key_is_full_data_key")
        if entry["sizes"][GOAL_SIZE]["summary"][what] < GOAL
    ]
    print(f"goal >= {GOAL:.0%} at {GOAL_SIZE}: " + ("met" if not missed else "missed for " + ", ".join(missed)))
    print(f"wrote {write_result('view_choice', figures)}")


if __name__ == "__main__":
    main()
