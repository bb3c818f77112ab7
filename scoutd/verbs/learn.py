"""``scoutctl filter`` and ``scoutctl train``: the paper's method on recorded demonstrations.

Owns: the wiring from recording files to the pure learning functions and back to files
(sidecars beside each recording, model bundles, figures), and what those verbs print. Must
never: compute the method itself (``scoutd.learning`` does) or write a model when anything
about the input is wrong.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING

from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import (SELECTION_METHODS, SelectionParams, SelectionResult, load_sidecar, save_sidecar,
                                       select, sidecar_path)
from scoutd.outputs import check_output

from scoutd.verbs.arguments import non_negative_float, positive_float, positive_int, whole_number
from scoutd.verbs.helpers import require_torch

if TYPE_CHECKING:
    from scoutd.learning.train import TrainResult


#: Below this many usable steps a 9-6-2 network learns noise; refuse rather than write a model.
MIN_TRAINING_STEPS = 50


def add_selection_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("characteristic-vector filter (defaults in docs/learning.md)")
    g.add_argument("--view", default=None, help="sensor view: auto, raw, pairs, rates, or a sum like raw+rates "
                   "(default auto: chosen from the recordings, with the reason and the runner-up printed)")
    g.add_argument("--method", choices=SELECTION_METHODS, default=None,
                   help="hysteresis (default) or paper (the plain slope threshold of the paper, as a baseline)")
    defaults = SelectionParams()
    g.add_argument("--key-threshold", type=positive_float, default=None, metavar="INCHES",
                   help="key sensors are those whose standard deviation is below this (default: --key-sensors)")
    g.add_argument("--key-sensors", type=positive_int, default=None, metavar="K",
                   help=f"use the K most consistent sensors as key sensors (default {defaults.key_count})")
    g.add_argument("--smoothing", choices=("moving_average", "kalman", "none"), default=None,
                   help=f"how the distance to the characteristic vector is smoothed before its slope is taken "
                        f"(default {defaults.smoothing})")
    g.add_argument("--smooth-window", type=positive_int, default=None, metavar="STEPS",
                   help=f"steps of the moving average (default: {defaults.smooth_window_s:g} s of steps)")
    g.add_argument("--slope-window", type=whole_number(2), default=None, metavar="STEPS",
                   help=f"steps of the centred least-squares slope window (default: {defaults.slope_window_s:g} s of steps)")
    g.add_argument("--tolerance", type=non_negative_float, default=None,
                   help="slope tolerance per second (default: calibrated from the data)")


def selection_params(args: argparse.Namespace) -> SelectionParams:
    overrides = {}
    if args.view:
        overrides["view"] = args.view
    if args.key_threshold is not None and args.key_sensors is not None:
        raise LearningError("give either --key-threshold or --key-sensors, not both")
    if args.key_threshold is not None:
        overrides.update(key_mode="absolute", key_threshold=args.key_threshold)
    if args.key_sensors is not None:
        overrides.update(key_mode="count", key_count=args.key_sensors)
    for name in ("smoothing", "smooth_window", "slope_window", "tolerance", "method"):
        if getattr(args, name, None) is not None:
            overrides[name] = getattr(args, name)
    return SelectionParams(**overrides)


def load_demos(paths: list[str], *, exclude_cut_short: bool = False, recover: bool = False) -> DemoArrays:
    """Recordings (.mcap) or CSV files, as one DemoArrays. Raises with the file named.

    ``exclude_cut_short`` leaves out interrupted episodes; ``recover`` writes the complete copy
    of a torn recording beside it (``meta["recovered_files"]``: (original, copy, note) each).
    """
    from scoutd.runtime import recording

    if not paths:
        raise LearningError("give at least one demonstration file")
    parts = []
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise LearningError(f"{p}: no such demonstration file")
        if p.suffix.lower() == ".csv":
            parts.append(_csv_via_import(p))
        else:
            parts.append(recording.load_demo_arrays([p], exclude_cut_short=exclude_cut_short, recover=recover))
    demo = parts[0] if len(parts) == 1 else DemoArrays.concatenate(parts)
    meta = {key: [item for part in parts for item in part.meta.get(key, [])] for key in ("recovered_files", "torn_files")}
    meta["excluded_cut_short_episodes"] = sum(part.meta.get("excluded_cut_short_episodes", 0) for part in parts)
    # the recorded tasks are kept for the default view
    meta["tasks"] = [t for part in parts for t in part.meta.get("tasks", [None])]
    demo = dataclasses.replace(demo, meta={**demo.meta, **meta})
    if demo.steps == 0:
        raise LearningError(f"{', '.join(paths)}: no usable steps (every episode discarded or empty)")
    return demo


def _csv_via_import(path: Path) -> DemoArrays:
    """A CSV goes through the same path as a recording: imported to MCAP in a temp dir, read back."""
    import tempfile

    from scoutd.runtime import recording

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / (path.stem + ".mcap")
        recording.import_csv(path, out)
        demo = recording.load_demo_arrays([out])
    return DemoArrays(demo.sonar_in, demo.cmd, demo.episode, demo.t, demo.label, demo.pose, str(path), demo.meta)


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
    params = selection_params(args)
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
            from scoutd.reports.filter_plots import plot_deviations, plot_selection_trajectory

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


@dataclasses.dataclass(frozen=True)
class TrainOutcome:
    """What ``train_from_files`` produced: the bundle written and what it was trained from."""

    path: Path
    trained: TrainResult
    selection: SelectionResult
    #: (torn original, its complete copy or None, why no copy) for each torn recording used.
    recovered_files: list[tuple[str, str | None, str]]
    excluded_interrupted_episodes: int


def train_from_files(files: list[str], out: str, *, params: SelectionParams, selection: str, seeds: int,
                     epochs: int, progress: bool | None = None, force: bool = False,
                     exclude_interrupted: bool = False) -> TrainOutcome:
    """Everything ``scoutctl train`` does.

    The selection is computed over all the files together, so one characteristic vector
    describes the whole training set (and, with the default view "auto", one view chosen from
    all of them). Nothing is written unless training succeeds, and
    never over an input, a file that is not a model bundle, or (unless ``force``) an existing
    bundle. A torn recording is trained on from its intact part, and its complete copy is
    written beside it (the outcome's ``recovered_files`` says where). Interrupted episodes
    are used unless ``exclude_interrupted``.
    """
    from scoutd.learning.bundle import save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.train import train

    out_path = check_output(out, "model", inputs=files, force=force)
    if not out_path.parent.exists():
        raise LearningError(f"{out_path.parent}: the folder for the model does not exist; create it first")
    demo = load_demos(files, exclude_cut_short=exclude_interrupted, recover=True)
    result = select(demo, params)
    usable = demo.steps if selection == "none" else int(result.keep.sum())
    if usable < MIN_TRAINING_STEPS:
        raise LearningError(
            f"the {selection!r} selection leaves {usable} of {demo.steps} steps, fewer than the "
            f"{MIN_TRAINING_STEPS} a network needs: record more demonstrations or loosen the filter "
            "(--tolerance, --key-sensors)")
    trained = train(demo, result, selection=selection, seeds=list(range(seeds)), epochs=epochs, progress=progress)
    calibration = calibrate_monitor(result, trained.train_mask | trained.val_mask, demo=demo)
    path = save_bundle(out_path, trained, result, calibration)
    return TrainOutcome(path, trained, result, list(demo.meta["recovered_files"]),
                        int(demo.meta["excluded_cut_short_episodes"]))


def cmd_train(args: argparse.Namespace) -> int:
    require_torch("scoutctl train")
    files = list(args.files)
    if args.append:
        from scoutd.runtime.recording import list_recordings

        files += [str(p) for p in list_recordings(args.append) if str(p) not in files]
    outcome = train_from_files(files, args.out, params=selection_params(args), selection=args.selection,
                               seeds=args.seeds, epochs=args.epochs, progress=None if not args.json else False,
                               force=args.force, exclude_interrupted=args.exclude_interrupted)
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
