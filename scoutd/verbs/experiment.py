"""``scoutctl experiment``: its parser, and printing the experiment job's progress and tables.

Owns: turning the verb's arguments into an ``ExperimentRequest`` and showing the report. Must
never: run any part of the experiment itself (``scoutd.jobs.experiment`` does).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scoutd.jobs.common import require_torch
from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.experiment import (
    EXPERIMENTS,
    SWEEP_ROWS,
    SWEEP_SIZE,
    ExperimentPlan,
    ExperimentRequest,
    check_experiment_out,
    check_sweep_out,
    run_experiment,
    run_sweep,
)
from scoutd.verbs.arguments import positive_int
from scoutd.verbs.helpers import example, layout, request_from_args
from scoutd.verbs.improve import add_improve_options, check_options, cmd_improve


def add_parser(sub) -> None:
    p = sub.add_parser(
        "experiment",
        help="reproduce the paper's experiments in simulation (Tables 1 and 2)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl experiment wall-follow --quick\n"
            "scoutctl experiment midline --out results/midline\n"
            "scoutctl experiment wall-follow --sweep\n"
            "scoutctl experiment improve --world room --rounds 3"
        ),
    )
    p.add_argument(
        "which",
        choices=(*EXPERIMENTS, "improve"),
        help="which experiment: wall-follow (Table 1), midline (Table 2), or improve (the ask-for-help loop)",
    )
    full, quick = ExperimentPlan.default, ExperimentPlan.QUICK
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a smaller version for CI ({quick['sets']} sets, {quick['seeds']} seeds, shorter runs)",
    )
    p.add_argument(
        "--seeds",
        type=positive_int,
        default=ExperimentRequest.default("seeds"),
        help=f"initial weight seeds per training set (default {full('seeds')}, {quick['seeds']} with --quick)",
    )
    p.add_argument(
        "--sets",
        type=positive_int,
        default=ExperimentRequest.default("sets"),
        help=f"demonstration sets (default {full('sets')}, {quick['sets']} with --quick)",
    )
    p.add_argument(
        "--out", default=ExperimentRequest.default("out"), help="output directory (default DATA/experiments/WHICH)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="run again into a directory an earlier experiment used, replacing its report and models",
    )
    p.add_argument(
        "--sweep",
        action="store_true",
        help=f"the demonstrator sweep: {len(SWEEP_ROWS)} ways of demonstrating "
        f"({', '.join(row.name for row in SWEEP_ROWS)}), each an experiment of "
        f"{SWEEP_SIZE['sets']} sets x {SWEEP_SIZE['seeds']} seeds (smaller with --quick), "
        "into DATA/experiments/WHICH-sweep",
    )
    p.add_argument(
        "--rows",
        type=row_names,
        default=ExperimentRequest.default("rows"),
        metavar="ROW[,ROW...]",
        help="with --sweep: run only these rows (comma-separated names, as listed for --sweep); "
        "sweep.md and sweep.json then cover those rows",
    )
    p.add_argument("--json", action="store_true", help="print the tables' figures as JSON")
    add_improve_options(p)
    p.set_defaults(func=cmd_experiment)


def row_names(text: str) -> tuple[str, ...]:
    """``share-40,drive-out-brisk`` -> the row names (checked against the sweep's by the request)."""
    return tuple(name.strip() for name in text.split(",") if name.strip())


def cmd_experiment(args) -> int:
    check_options(args)
    if args.which == "improve":
        return cmd_improve(args)
    require_torch("scoutctl experiment")
    request = request_from_args(ExperimentRequest, args)
    out = Path(request.out) if request.out else layout(args).experiments / request.out_name()
    listeners = Listeners([] if args.json else [CallbackListener(lambda event: print(event.text, flush=True))])
    if request.sweep:
        check_sweep_out(out, force=request.force, rows=request.rows)
        sweep = run_sweep(request.which, out, quick=request.quick, listeners=listeners, rows=request.rows)
        report_md, figure, seconds, as_json = out / "sweep.md", sweep.plot, sweep.seconds, sweep.to_json()
    else:
        check_experiment_out(out, force=request.force)
        result = run_experiment(request.plan(), out, listeners=listeners)
        report_md, figure, seconds, as_json = out / "report.md", result.plot, result.seconds, result.to_json()
    if args.json:
        print(json.dumps(as_json, indent=2, default=float))
    else:
        print()
        print(report_md.read_text())
        print(f"report: {report_md}, {report_md.with_suffix('.json')}; figure: {figure}; {seconds:.0f} s")
    return 0
