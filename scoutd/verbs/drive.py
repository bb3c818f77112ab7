"""``scoutctl drive``: its parser, and printing the drive job's legs and link counters.

Owns: turning the verb's arguments into a ``DriveRequest`` and showing what it reports. Must
never: drive the robot itself (``scoutd.jobs.drive`` does).
"""

from __future__ import annotations

import argparse
import json
import sys

from scoutd.jobs.drive import DriveRequest, run_drive
from scoutd.jobs.events import CallbackListener, JobEvent, Listeners
from scoutd.runtime.loop import WIRE_LIMIT_HZ, Tick
from scoutd.verbs.arguments import rate_hz
from scoutd.verbs.helpers import (
    add_live_option,
    add_robot_options,
    example,
    fmt_counters,
    fmt_pose,
    fmt_state,
    request_from_args,
    robot_choice,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "drive",
        help="drive a short scripted route and print state and odometry",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl drive --sim\nscoutctl drive --robot /dev/ttyS0 --json\nscoutctl drive --sim --live"),
    )
    add_robot_options(p)
    add_live_option(p)
    p.add_argument(
        "--rate",
        type=rate_hz(WIRE_LIMIT_HZ),
        default=DriveRequest.default("rate"),
        help="control rate in Hz (default %(default)s)",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_drive)


class _TickLines:
    """``-v``: one line per tick."""

    def on_tick(self, tick: Tick) -> None:
        leg = tick.annotations.get("leg")
        late = f" ({tick.skipped_before} ticks skipped before)" if tick.skipped_before else ""
        print(
            f"  tick {tick.index:4d} t={tick.host_monotonic_s:7.2f} s {leg or '-':<18} cmd R,L={tick.command} "
            f"{fmt_state(tick.state)}{late}"
        )


def _print_notice(event: JobEvent) -> None:
    if event.kind == "notice":
        print(event.text, file=sys.stderr, flush=True)


def _print_event(event: JobEvent) -> None:
    if event.kind == "started":
        print(
            f"{event.text}; odometry starts at 0 where the route starts, headings in degrees, "
            "counter-clockwise positive"
        )
    elif event.kind == "leg":
        truth = event.detail.get("true_pose")
        truth_text = f"\n    true pose (simulation, world frame) {fmt_pose(*truth)}" if truth else ""
        print(f"after {event.detail['leg']:<18} {fmt_state(event.detail['state'])}{truth_text}")


def cmd_drive(args: argparse.Namespace) -> int:
    listeners = Listeners([CallbackListener(_print_notice)] + ([] if args.json else [CallbackListener(_print_event)]))
    verbose = getattr(args, "verbose", False)
    result = run_drive(
        request_from_args(DriveRequest, args),
        robot_choice(args),
        listeners=listeners,
        tick_listeners=[_TickLines()] if verbose and not args.json else [],
    )
    counters = result.link_counters
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        print(
            f"{result.ticks} ticks, {result.late_ticks} late; link: {counters.frames} replies, "
            f"{counters.bad_frames} bad frames, {counters.timeouts} timeouts"
        )
        if verbose:
            print("link counters: " + fmt_counters(counters))
    return 0
