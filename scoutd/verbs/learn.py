"""``scoutctl filter`` and ``scoutctl train``: the paper's method on recorded demonstrations.

Owns: the wiring from recording files to the pure learning functions and back to files
(sidecars beside each recording, model bundles, figures), and what those verbs print. Must
never: compute the method itself (``scoutd.learning`` does) or write a model when anything
about the input is wrong.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scoutd.jobs.learning import (
    SMOOTHING,
    TRAIN_SELECTIONS,
    SelectionRequest,
    TrainRequest,
    load_demos,
    run_training,
)
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import (
    SELECTION_METHODS,
    SelectionParams,
    SelectionResult,
    load_sidecar,
    save_sidecar,
    select,
    sidecar_path,
)
from scoutd.outputs import check_output
from scoutd.verbs.arguments import (
    non_negative_float,
    positive_float,
    positive_int,
    whole_number,
)
from scoutd.verbs.helpers import example, request_from_args


def add_parser(sub) -> None:
    p = sub.add_parser("filter", help="run the characteristic-vector filter on demonstrations and write sidecars",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=example("scoutctl filter demos/wall-follow-left-*.mcap --plot figures/\n"
                                      "scoutctl filter demos/midline.mcap --view pairs --json"))
    p.add_argument("files", nargs="+", metavar="FILE", help="recordings (.mcap) or CSV files")
    add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print everything, including every episode's per-step mask")
    p.add_argument("--plot", metavar="DIR", default=None, help="write the paper's Figure 2 and Figure 3 as PNGs into DIR")
    p.set_defaults(func=cmd_filter)

    d = TrainRequest.default
    p = sub.add_parser("train", help="train the policy network on filtered demonstrations",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=example("scoutctl train demos/*.mcap --out wall.pt\n"
                                      "scoutctl train demos/*.mcap --out wall-raw.pt --selection none --seeds 5 --json"))
    p.add_argument("files", nargs="*", metavar="FILE", help="recordings (.mcap) or CSV files")
    p.add_argument("--out", required=True, metavar="MODEL", help="model bundle to write (atomically)")
    p.add_argument("--selection", choices=TRAIN_SELECTIONS, default=d("selection"),
                   help="training set: auto = filtered (default %(default)s), none = unfiltered, "
                        "truth = ground-truth filtered (simulation)")
    p.add_argument("--seeds", type=positive_int, default=d("seeds"), help="number of initial weight seeds (default %(default)s)")
    p.add_argument("--epochs", type=positive_int, default=d("epochs"), help="epochs per network (default %(default)s)")
    p.add_argument("--append", metavar="DIR", default=d("append"),
                   help="also train on every recording in DIR (e.g. interventions)")
    p.add_argument("--force", action="store_true", help="replace an existing model bundle at --out")
    p.add_argument("--exclude-interrupted", action="store_true",
                   help="leave out episodes cut short (Ctrl-C, or a crash); by default their steps are used")
    add_selection_options(p)
    p.add_argument("--json", action="store_true", help="print the training summary as JSON")
    p.set_defaults(func=cmd_train)


def add_selection_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("characteristic-vector filter (defaults in docs/learning.md)")
    g.add_argument("--view", default=None, help="sensor view: auto, raw, pairs, rates, or a sum like raw+rates "
                   "(default auto: chosen from the recordings, with the reason and the runner-up printed)")
    g.add_argument("--method", choices=SELECTION_METHODS, default=SelectionRequest.default("method"),
                   help="hysteresis (default) or paper (the plain slope threshold of the paper, as a baseline)")
    defaults = SelectionParams()
    g.add_argument("--key-threshold", type=positive_float, default=None, metavar="INCHES",
                   help="key sensors are those whose standard deviation is below this (default: --key-sensors)")
    g.add_argument("--key-sensors", type=positive_int, default=None, metavar="K",
                   help=f"use the K most consistent sensors as key sensors (default {defaults.key_count})")
    g.add_argument("--smoothing", choices=SMOOTHING, default=None,
                   help=f"how the distance to the characteristic vector is smoothed before its slope is taken "
                        f"(default {defaults.smoothing})")
    g.add_argument("--smooth-window", type=positive_int, default=None, metavar="STEPS",
                   help=f"steps of the moving average (default: {defaults.smooth_window_s:g} s of steps)")
    g.add_argument("--slope-window", type=whole_number(2), default=None, metavar="STEPS",
                   help=f"steps of the centred least-squares slope window (default: {defaults.slope_window_s:g} s of steps)")
    g.add_argument("--tolerance", type=non_negative_float, default=None,
                   help="slope tolerance per second (default: calibrated from the data)")


def selection_request(args: argparse.Namespace) -> SelectionRequest:
    return request_from_args(SelectionRequest, args)


def _previous_sidecar(path: Path) -> str | None:
    """What an existing sidecar at ``path`` said, in a few words; None when there is none."""
    if not path.exists():
        return None
    try:
        old = load_sidecar(path)
    except LearningError:
        return "unreadable"
    return f"view {old.view}, key sensors {', '.join(old.key_names)}, kept {old.kept_fraction:.1%}"


def _episode_table(demo: DemoArrays, result: SelectionResult) -> list[dict]:
    rows = []
    for eid, part in demo.episode_slices():
        row = {"episode": eid, "steps": int(part.stop - part.start), "kept_fraction": float(result.keep[part].mean())}
        rows.append(row)
    return rows


def _filter_outputs(path: str, plot_dir: str | None) -> tuple[Path, list[Path]]:
    """The sidecar and figures ``filter`` writes for ``path``, checked before any work: ours are
    regenerated, a file of any other kind in their place is never replaced."""
    sidecar = check_output(sidecar_path(path), "sidecar", inputs=[path])
    figures = []
    if plot_dir:
        stem = Path(path).stem
        figures = [check_output(Path(plot_dir) / f"{stem}-{name}.png", "figure", inputs=[path])
                   for name in ("deviation", "selection")]
    return sidecar, figures


def _print_view_choice(result: SelectionResult) -> None:
    choice = result.extra.get("view_choice")
    if choice:
        print(f"  {choice['reason']}")
        if choice["warning"]:
            print(f"  warning: {choice['warning']}")


def cmd_filter(args: argparse.Namespace) -> int:
    params = selection_request(args).selection_params()
    report = []
    outputs = {path: _filter_outputs(path, args.plot) for path in args.files}
    for path in args.files:
        demo = load_demos([path])
        result = select(demo, params)
        previous = _previous_sidecar(sidecar_path(path))
        sidecar = save_sidecar(result, path)
        entry = {
            "file": str(path), "sidecar": str(sidecar), "view": result.view,
            "replaced": previous,
            "key_sensors": result.key_names, "characteristic_vector": result.characteristic_vector.tolist(),
            "tolerance": result.tolerance, "kept_fraction": result.kept_fraction,
            "episodes": _episode_table(demo, result), "scores": result.scores,
            "view_choice": result.extra.get("view_choice"),
        }
        if args.plot:
            from scoutd.reports.filter_plots import (
                plot_deviations,
                plot_selection_trajectory,
            )

            deviation_png, selection_png = outputs[path][1]
            entry["plots"] = [str(plot_deviations(result, deviation_png)),
                              str(plot_selection_trajectory(demo, result, selection_png))]
        if args.json:
            entry["masks"] = {str(eid): result.keep[part].astype(int).tolist() for eid, part in demo.episode_slices()}
            entry["selection"] = result.to_json_dict()
        report.append(entry)
        if not args.json:
            cv = ", ".join(f"{n}={v:.1f}" for n, v in zip(result.key_names, result.characteristic_vector))
            print(f"{path}")
            _print_view_choice(result)
            print(f"  key sensors: {', '.join(result.key_names)}; characteristic vector: {cv}")
            print(f"  slope tolerance {result.tolerance:.3g}/s; kept {result.kept_fraction:.1%} of {demo.steps} steps")
            for row in entry["episodes"]:
                print(f"    episode {row['episode']}: kept {row['kept_fraction']:.1%} of {row['steps']} steps")
            if result.scores:
                s = result.scores
                print(f"  against the ground truth: precision {s['precision']:.2f}, recall {s['recall']:.2f} "
                      f"of the dropped steps")
            if previous is None:
                print(f"  sidecar: {sidecar}")
            else:
                print(f"  replaced {sidecar} (previous: {previous})")
            for plot in entry.get("plots", []):
                print(f"  figure: {plot}")
    if args.json:
        print(json.dumps(report if len(report) > 1 else report[0], indent=2))
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    request = request_from_args(TrainRequest, args, files=tuple(args.files))
    files = request.all_files()
    outcome = run_training(request, progress=None if not args.json else False, verb="scoutctl train")
    path, trained, result = outcome.path, outcome.trained, outcome.selection
    recovered = [{"file": original, "copy": copy, "note": note} for original, copy, note in outcome.recovered_files]
    summary = {"model": str(path), "files": files, **trained.summary(), "view": result.view,
               "view_choice": result.extra.get("view_choice"),
               "key_sensors": result.key_names, "kept_fraction": result.kept_fraction,
               "recovered_files": recovered, "excluded_interrupted_episodes": outcome.excluded_interrupted_episodes}
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
    else:
        for r in recovered:
            where = f"a complete copy is in {r['copy']}" if r["copy"] else r["note"]
            print(f"{r['file']} was torn (a crash cut it): trained on its readable part; {where}")
        if summary["excluded_interrupted_episodes"]:
            print(f"left out {summary['excluded_interrupted_episodes']} interrupted episode(s) (--exclude-interrupted)")
        best = trained.per_seed[trained.best_index]
        _print_view_choice(result)
        print(f"trained {len(trained.per_seed)} networks {trained.layer_sizes} on {summary['train_steps']} steps "
              f"(selection {args.selection}, view {result.view}, {result.kept_fraction:.1%} kept); best seed {best['seed']}")
        for s in trained.per_seed:
            print("  " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in s.items()))
        print(f"model: {path}")
    return 0
