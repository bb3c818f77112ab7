"""``scoutctl experiment improve``: its options, and printing the improve job's rounds and report.

Owns: the options only ``improve`` takes (``--world``, ``--rounds``, ``--runs``, ...), turning them into an
``ImproveRequest`` and showing the report. Must never: run any part of the loop itself
(``scoutd.jobs.improve`` does).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from scoutd.jobs.common import require_torch
from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.improve import (
    IMPROVE_WORLDS,
    KNOWN_INPUTS,
    VALIDATIONS,
    ImprovePlan,
    ImproveRequest,
    check_improve_out,
    run_improve,
    table,
)
from scoutd.verbs.arguments import non_negative_int, positive_int
from scoutd.verbs.helpers import CliError, layout

#: The options of the paper's experiments that mean nothing to ``improve``, and the reverse.
PAPER_ONLY = ("seeds", "sets", "force", "sweep", "rows")
IMPROVE_ONLY = (
    "world",
    "rounds",
    "runs",
    "original_runs",
    "reselect_view",
    "validation",
    "base_share",
    "seed_check_runs",
    "region_check_runs",
    "warm_start",
    "known_inputs",
    "known_radius",
    "forget_limit",
    "first_sim_seed",
)


def add_improve_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("improve (the ask-for-help loop, beyond the paper)")
    g.add_argument(
        "--world",
        choices=tuple(IMPROVE_WORLDS),
        default=None,
        help="the world that differs from training: "
        + "; ".join(f"{name}: {what}" for name, what in IMPROVE_WORLDS.items())
        + f" (default {ImproveRequest.default('world')})",
    )
    g.add_argument(
        "--rounds",
        type=positive_int,
        default=None,
        help="times the network is retrained on the interventions and run again "
        f"(default {ImproveRequest.default('rounds')}; round 0, the base network, is always run)",
    )
    g.add_argument(
        "--runs",
        type=positive_int,
        default=None,
        help="runs in the changed world per round, the emulator seeded 7, 8, ... the same every round "
        f"(default {ImprovePlan.runs_per_round}, {ImprovePlan.QUICK['runs_per_round']} with --quick): "
        "alerts are one or two a run, so more runs narrow their mean",
    )
    g.add_argument(
        "--original-runs",
        type=positive_int,
        default=None,
        metavar="N",
        help="runs on the original task per round, seeded as the runs in the changed world "
        f"(default {ImprovePlan.original_runs}, {ImprovePlan.QUICK['original_runs']} with --quick): one run's "
        "error moves by millimetres with the noise, so the 10 %% goal is judged on their mean",
    )
    g.add_argument(
        "--reselect-view",
        action="store_true",
        default=None,
        help="let every retraining choose its view and key sensors again from base demonstrations plus "
        "interventions (default: keep the ones round 0 chose from the base demonstrations)",
    )
    g.add_argument(
        "--validation",
        choices=VALIDATIONS,
        default=None,
        help="the episodes each retraining holds out to choose its seed: apart = the last base "
        "demonstration and the oldest interventions, each on their own; together = the last episodes of "
        "all (the oldest interventions only, blind to the original task); none = nothing held out, every "
        "training sees every step (measured worse, docs/learning.md §7); the newest interventions always "
        f"train (default {ImproveRequest.default('validation')})",
    )
    g.add_argument(
        "--base-share",
        type=float,
        default=None,
        metavar="SHARE",
        help="the base demonstrations' least share of each retraining's loss against all the interventions "
        "(train --base-share; default off, every step weighs the same; 0: off)",
    )
    g.add_argument(
        "--seed-check-runs",
        type=non_negative_int,
        default=None,
        metavar="N",
        help="runs on the original task per seed after each training, on emulator seeds "
        f"{ImprovePlan.seed_check_first_sim_seed} on (never the scored runs' seeds); the seed with the lowest mean "
        f"error is kept (default {ImprovePlan.seed_check_runs}; 0: keep the lowest validation loss's seed)",
    )
    g.add_argument(
        "--region-check-runs",
        type=non_negative_int,
        default=None,
        metavar="N",
        help="runs in the test world per seed after each retraining, on the same emulator seeds; among the seeds "
        "within the forget limit the one with the fewest requests for help (alerts and contacts) in the changed "
        f"region is kept (default {ImprovePlan.region_check_runs}; 0: the original task alone chooses)",
    )
    g.add_argument(
        "--warm-start",
        action="store_true",
        default=None,
        help="every retraining's seeds start from the network the robot runs (its weights, re-expressed for the "
        "new training set's input scaling) instead of afresh; one the forget limit holds back is retrained afresh "
        "(default: afresh; measured worse: its retrainings touched the wall in 2 of 7 hallway-narrowing loops)",
    )
    g.add_argument(
        "--known-inputs",
        choices=KNOWN_INPUTS,
        default=None,
        help="each retraining: an intervention step whose inputs lie among the base demonstrations' (the "
        "original task already answers there, and the person's command conflicts) is kept as recorded, "
        "dropped, or trained with the base neighbours' mean command "
        f"(default {ImprovePlan.known_inputs})",
    )
    g.add_argument(
        "--known-radius",
        type=float,
        default=None,
        metavar="R",
        help="with --known-inputs: inputs are the base's where their mean distance to the nearest base steps, "
        f"in the base's standard deviations, is under R (default {ImprovePlan.known_radius:g})",
    )
    g.add_argument(
        "--forget-limit",
        type=float,
        default=None,
        metavar="X",
        help="a retraining whose kept seed drives the original task's check runs more than X times round 0's "
        "error there is not deployed: the round runs the model before it "
        f"(default {ImprovePlan.forget_limit:g}; 0: deploy every retraining)",
    )
    g.add_argument(
        "--first-sim-seed",
        type=non_negative_int,
        default=None,
        metavar="N",
        help="the emulator seed of the first scored run in the test world and on the original task, the others "
        f"following it (default {ImprovePlan.first_sim_seed}); another value is another draw of the runs and "
        "their hand-overs",
    )


def check_options(args: argparse.Namespace) -> None:
    """One clear error for an option the chosen experiment does not take."""
    improve = args.which == "improve"
    for name in PAPER_ONLY if improve else IMPROVE_ONLY:
        if getattr(args, name, None) not in (None, False, ()):
            other = "wall-follow and midline" if improve else "improve"
            flag = "--" + name.replace("_", "-")
            raise CliError(f"{flag} is an option of `scoutctl experiment {other}` only; leave it out here")


def cmd_improve(args: argparse.Namespace) -> int:
    require_torch("scoutctl experiment improve")
    request = ImproveRequest(
        world=args.world or ImproveRequest.default("world"),
        rounds=args.rounds or ImproveRequest.default("rounds"),
        quick=args.quick,
        out=args.out,
        reselect_view=bool(args.reselect_view),
        validation=args.validation or ImproveRequest.default("validation"),
        runs=args.runs,
        original_runs=args.original_runs,
        base_share=args.base_share,
        seed_check_runs=args.seed_check_runs,
        region_check_runs=args.region_check_runs,
        warm_start=bool(args.warm_start),
        known_inputs=args.known_inputs,
        known_radius=args.known_radius,
        forget_limit=args.forget_limit,
        first_sim_seed=args.first_sim_seed,
    )
    out = Path(request.out) if request.out else layout(args).experiments / "improve"
    check_improve_out(out)
    listeners = Listeners([] if args.json else [CallbackListener(lambda event: print(event.text, flush=True))])
    report = run_improve(request.plan(), out, listeners=listeners)
    if args.json:
        print(json.dumps(report, indent=2, default=float))
    else:
        print()
        print("\n".join(table(report)))
        print()
        print((out / "report.md").read_text().split("## Goals", 1)[1].split("## Figures", 1)[0].strip())
        print(
            f"\nreport: {out / 'report.md'}, {out / 'report.json'}; figures: {out}/round-*.png; "
            f"{report['seconds']:.0f} s"
        )
    return 0
