"""``scoutctl filter`` and ``scoutctl train``: the paper's method on recorded demonstrations.

Owns: those verbs' parsers, turning their arguments into a ``FilterRequest`` or
``TrainRequest``, and printing what the jobs report (each file's filter report, the training
summary). Must never: run the filter or training itself (``scoutd.jobs.learning`` does).
"""

from __future__ import annotations

import argparse
import json
import sys

from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.learning import (
    CHOOSE_FROM,
    SMOOTHING,
    TRAIN_SELECTIONS,
    FilterRequest,
    FilterResult,
    SelectionRequest,
    TrainOutcome,
    TrainRequest,
    run_filter,
    run_training,
)
from scoutd.learning.selection import SELECTION_METHODS, SelectionParams, SelectionResult
from scoutd.verbs.arguments import (
    non_negative_float,
    positive_float,
    positive_int,
    whole_number,
)
from scoutd.verbs.helpers import example, request_from_args


def add_parser(sub) -> None:
    p = sub.add_parser(
        "filter",
        help="run the characteristic-vector filter on demonstrations and write sidecars",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl filter demos/wall-follow-left-*.mcap --plot figures/\n"
            "scoutctl filter demos/midline.mcap --view pairs --json"
        ),
    )
    p.add_argument("files", nargs="+", metavar="FILE", help="recordings (.mcap) or CSV files")
    add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print everything, including every episode's per-step mask")
    p.add_argument(
        "--plot",
        metavar="DIR",
        default=FilterRequest.default("plot"),
        help="write the paper's Figure 2 and Figure 3 as PNGs into DIR",
    )
    p.set_defaults(func=cmd_filter)

    d = TrainRequest.default
    p = sub.add_parser(
        "train",
        help="train the policy network on filtered demonstrations",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl train demos/*.mcap --out wall.safetensors\n"
            "scoutctl train demos/*.mcap --out wall-raw.safetensors --selection none --seeds 5 --json"
        ),
    )
    p.add_argument("files", nargs="*", metavar="FILE", help="recordings (.mcap) or CSV files")
    p.add_argument("--out", required=True, metavar="MODEL", help="model bundle to write (atomically)")
    p.add_argument(
        "--selection",
        choices=TRAIN_SELECTIONS,
        default=d("selection"),
        help="training set: auto = filtered (default %(default)s), none = unfiltered, "
        "truth = ground-truth filtered (simulation)",
    )
    p.add_argument(
        "--seeds", type=positive_int, default=d("seeds"), help="number of initial weight seeds (default %(default)s)"
    )
    p.add_argument("--epochs", type=positive_int, default=d("epochs"), help="epochs per network (default %(default)s)")
    p.add_argument(
        "--append", metavar="DIR", default=d("append"), help="also train on every recording in DIR (e.g. interventions)"
    )
    p.add_argument(
        "--base-share",
        type=float,
        default=d("base_share"),
        metavar="SHARE",
        help="with --append: the FILEs weigh at least this share of the loss as a group, however many "
        "steps DIR adds (between 0 and 1; 0.5: as much as DIR; default: every step the same)",
    )
    p.add_argument(
        "--choose-from",
        choices=CHOOSE_FROM,
        default=d("choose_from"),
        help="with --append: choose the view and key sensors from the FILEs alone, the taught task, and filter "
        "DIR's recordings the same way (files, the default), or from all of them together (all); "
        "--key-sensor overrides both",
    )
    p.add_argument("--force", action="store_true", help="replace an existing model bundle at --out")
    p.add_argument(
        "--exclude-interrupted",
        action="store_true",
        help="leave out episodes cut short (Ctrl-C, or a crash); by default their steps are used",
    )
    add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print the training summary as JSON")
    p.set_defaults(func=cmd_train)


def add_selection_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("characteristic-vector filter (defaults in docs/learning.md)")
    g.add_argument(
        "--view",
        default=None,
        help="sensor view: auto, raw, pairs, rates, or a sum like raw+rates "
        "(default auto: chosen from the recordings, with the reason and the runner-up printed)",
    )
    g.add_argument(
        "--method",
        choices=SELECTION_METHODS,
        default=SelectionRequest.default("method"),
        help="refined (default: two passes, edges cut to each stretch's steep part), hysteresis (one pass), "
        "or paper (the plain slope threshold of the paper, as a baseline)",
    )
    defaults = SelectionParams()
    g.add_argument(
        "--key-threshold",
        type=positive_float,
        default=None,
        metavar="INCHES",
        help="key sensors are those whose standard deviation is below this (default: --key-sensors)",
    )
    g.add_argument(
        "--key-sensors",
        type=positive_int,
        default=None,
        metavar="K",
        help=f"use the K most consistent sensors as key sensors (default {defaults.key_count})",
    )
    g.add_argument(
        "--key-sensor",
        dest="key_sensor",
        action="append",
        type=str,
        default=[],
        metavar="NAME",
        help="use exactly this sensor of --view as a key sensor (repeat for more), e.g. when retraining with "
        "--append keep the one the base demonstrations chose (scoutctl model show names it)",
    )
    g.add_argument(
        "--smoothing",
        choices=SMOOTHING,
        default=None,
        help=f"how the distance to the characteristic vector is smoothed before its slope is taken "
        f"(default {defaults.smoothing})",
    )
    g.add_argument(
        "--smooth-window",
        type=positive_int,
        default=None,
        metavar="STEPS",
        help=f"steps of the moving average (default: {defaults.smooth_window_s:g} s of steps)",
    )
    g.add_argument(
        "--slope-window",
        type=whole_number(2),
        default=None,
        metavar="STEPS",
        help="steps of the centred least-squares slope window (default: 4 s of steps for refined, 3 s for "
        "hysteresis and paper)",
    )
    g.add_argument(
        "--tolerance",
        type=non_negative_float,
        default=None,
        help="slope tolerance per second (default: calibrated from the data)",
    )


def print_view_choice(result: SelectionResult | FilterResult) -> None:
    choice = result.view_choice if isinstance(result, FilterResult) else result.extra.get("view_choice")
    if choice:
        print(f"  {choice['reason']}")
        if choice["warning"]:
            print(f"  warning: {choice['warning']}")


def print_filter_result(result: FilterResult) -> None:
    """One file's filter report as a person reads it (``scoutctl filter`` and the quickstart)."""
    cv = ", ".join(f"{n}={v:.1f}" for n, v in zip(result.key_sensors, result.characteristic_vector, strict=True))
    print(f"{result.file}")
    print_view_choice(result)
    print(f"  key sensors: {', '.join(result.key_sensors)}; characteristic vector: {cv}")
    print(f"  slope tolerance {result.tolerance:.3g}/s; kept {result.kept_fraction:.1%} of {result.steps} steps")
    for row in result.episodes:
        print(f"    episode {row['episode']}: kept {row['kept_fraction']:.1%} of {row['steps']} steps")
    if result.scores:
        s = result.scores
        print(
            f"  against the ground truth: precision {s['precision']:.2f}, recall {s['recall']:.2f} of the dropped steps"
        )
    if result.replaced is None:
        print(f"  sidecar: {result.sidecar}")
    else:
        print(f"  replaced {result.sidecar} (previous: {result.replaced})")
    for plot in result.plots:
        print(f"  figure: {plot}")


def cmd_filter(args: argparse.Namespace) -> int:
    request = request_from_args(
        FilterRequest, args, files=tuple(str(f) for f in args.files), key_sensor_names=tuple(args.key_sensor)
    )
    printer = [] if args.json else [CallbackListener(lambda event: print_filter_result(event.detail["result"]))]
    results = run_filter(request, listeners=Listeners(printer))
    if args.json:
        report = [r.to_json() for r in results]
        print(json.dumps(report if len(report) > 1 else report[0], indent=2))
    return 0


def print_train_outcome(outcome: TrainOutcome) -> None:
    """A training run as a person reads it (``scoutctl train`` and the quickstart)."""
    trained, result = outcome.trained, outcome.selection
    for original, copy, note in outcome.recovered_files:
        where = f"a complete copy is in {copy}" if copy else note
        print(f"{original} was torn (a crash cut it): trained on its readable part; {where}")
    if outcome.excluded_interrupted_episodes:
        print(f"left out {outcome.excluded_interrupted_episodes} interrupted episode(s) (--exclude-interrupted)")
    for line in outcome.skipped_short_episodes:
        print(f"left out {line} (--append)")
    best = trained.per_seed[trained.best_index]
    print_view_choice(result)
    if result.extra.get("chosen_from"):
        print(f"  {result.extra['chosen_from']}")
    print(
        f"trained {len(trained.per_seed)} networks {trained.layer_sizes} on {int(trained.train_mask.sum())} steps "
        f"(selection {trained.selection}, view {result.view}, {result.kept_fraction:.1%} kept); "
        f"best seed {best['seed']}"
    )
    for s in trained.per_seed:
        print("  " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items()))
    print(
        "steps by robot: "
        + ", ".join(
            f"{robot} {row['steps']} ({row['train_steps']} trained)" for robot, row in outcome.steps_by_robot.items()
        )
    )
    print(f"model: {outcome.path}")


def cmd_train(args: argparse.Namespace) -> int:
    request = request_from_args(TrainRequest, args, files=tuple(args.files), key_sensor_names=tuple(args.key_sensor))
    outcome = run_training(request, progress=None if not args.json else False, verb="scoutctl train")
    for line in outcome.duplicate_files:
        print(f"scoutctl train: note: {line}", file=sys.stderr)
    if args.json:
        print(json.dumps(outcome.to_json(), indent=2, default=float))
    else:
        print_train_outcome(outcome)
    return 0
