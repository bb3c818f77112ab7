"""``scoutctl quickstart``: its parser, and printing the quickstart job's stages.

Owns: turning the verb's arguments into a ``QuickstartRequest`` and showing each stage as it
begins and ends. Must never: run a stage itself (``scoutd.jobs.quickstart`` composes the jobs).
"""

from __future__ import annotations

import argparse

from scoutd.jobs.events import JobEvent, Listeners
from scoutd.jobs.quickstart import QuickstartRequest, run_quickstart
from scoutd.verbs.arguments import non_negative_int, positive_int, positive_seconds
from scoutd.verbs.demo import StatusLine
from scoutd.verbs.helpers import example, fmt_state, layout, request_from_args
from scoutd.verbs.learn import print_filter_result, print_train_outcome


def add_parser(sub) -> None:
    d = QuickstartRequest.default
    p = sub.add_parser(
        "quickstart",
        help="the main job on the emulated robot",
        description="The whole method on the emulated robot, in five steps: drive a short route, "
        "record demonstrations of left wall-following, filter them, train the network, "
        "and run it with the on-line monitor (along a wall, then where the wall ends).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl quickstart\nscoutctl quickstart --episodes 2 --epochs 40 --out /tmp/qs"),
    )
    p.add_argument(
        "--seed", type=non_negative_int, default=d("seed"), help="seed of the simulation (default %(default)s)"
    )
    p.add_argument(
        "--out",
        default=d("out"),
        help="where the recordings, model and figures go (default a new folder "
        "DATA/quickstart/DATE-TIME; the requests go to DATA/requests.jsonl)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        default=d("force"),
        help="run again into a folder an earlier quickstart used, replacing its model",
    )
    p.add_argument(
        "--episodes", type=positive_int, default=d("episodes"), help="demonstration episodes (default %(default)s)"
    )
    p.add_argument(
        "--episode-time",
        type=positive_seconds,
        default=d("episode_time"),
        help="seconds per episode (default %(default)s)",
    )
    p.add_argument("--seeds", type=positive_int, default=d("seeds"), help="network seeds (default %(default)s)")
    p.add_argument("--epochs", type=positive_int, default=d("epochs"), help="epochs per network (default %(default)s)")
    p.set_defaults(func=cmd_quickstart)


def _print_run(run) -> None:
    m = run.result.metrics
    print(f"  mean vector difference   {m.mean_vector_difference:8.2f}")
    print(f"  forward progress         {m.progress_m:8.2f} m  {m.failure_text()}")
    print(f"  collisions {m.collisions}, alerts {m.alerts}; plot: {run.plot}")
    for a in run.result.alerts:
        print(f"  alert at t={a['t']:.1f} s: {a['description']}")


class _StagePrinter:
    """Each stage's header as it begins, its events, and its result as it ends."""

    def __init__(self) -> None:
        self.status = StatusLine()

    def on_job_event(self, event: JobEvent) -> None:
        kind, detail = event.kind, event.detail
        if kind == "progress":
            self.status(event.text)
        elif kind == "step":
            print(f"\n[{detail['stage']}/{detail['stages']}] {event.text}", flush=True)
        elif kind == "leg":
            print(f"after {detail['leg']:<18} {fmt_state(detail['state'])}")
        elif kind in ("episode", "notice"):
            if kind == "episode":
                self.status.done()  # the status line ends before the episodes are listed
            print(event.text, flush=True)
        elif kind == "filtered":
            print_filter_result(detail["result"])
        elif kind == "step_done":
            self._stage_done(event)

    def _stage_done(self, event: JobEvent) -> None:
        stage, result = event.detail["stage"], event.detail["result"]
        if stage == 4:
            print_train_outcome(result)
        elif stage == 5:
            print(f"\n-- world {event.detail['world']}")
            _print_run(result)
        elif stage != 3:  # the filter's report was printed with its ``filtered`` event
            print(event.text)


def cmd_quickstart(args: argparse.Namespace) -> int:
    """The whole pipeline on the emulated robot: record, filter, train, run with the monitor."""
    request = request_from_args(QuickstartRequest, args)
    printer = _StagePrinter()
    try:
        result = run_quickstart(request, data=layout(args), listeners=Listeners([printer]), verb="scoutctl quickstart")
    finally:
        printer.status.done()
    print(
        f"\neverything is in {result.out}/ (recordings, sidecars, model, figures); the requests are in "
        f"{result.requests} (`scoutctl requests` lists them)"
    )
    return 0
