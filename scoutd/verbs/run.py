"""``scoutctl run``, ``requests`` and ``monitor``: their parsers, and printing what the
policy-run and monitor-replay jobs report.

Owns: turning those verbs' arguments into requests (``scoutd.jobs``), the end-of-run metrics
table, the trajectory plot with alert markers (the paper's Figures 4 and 6) and the listing
of requests and alerts. Must never: set up a run itself (``scoutd.jobs.policy_run`` does),
compute the method (``scoutd.learning``) or bypass the control loop.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from scoutd.jobs.common import INPUTS, ON_ALERT, TASKS, new_session_path
from scoutd.jobs.events import CallbackListener, JobEvent, Listeners
from scoutd.jobs.monitor_replay import MonitorReplayRequest, replay_recording
from scoutd.jobs.policy_run import RunRequest, Trace, installed_model, run_policy
from scoutd.learning.metrics import RunMetrics
from scoutd.outputs import OutputRefusedError, check_output
from scoutd.reports.run_plots import plot_run_result
from scoutd.runtime.loop import WIRE_LIMIT_HZ, Tick
from scoutd.runtime.requests import RequestsLog
from scoutd.verbs.arguments import positive_seconds, rate_hz
from scoutd.verbs.helpers import (
    CliError,
    add_live_option,
    add_robot_options,
    example,
    fmt_counters,
    fmt_state,
    layout,
    request_from_args,
    robot_choice,
)


def add_parser(sub) -> None:
    d = RunRequest.default
    p = sub.add_parser(
        "run",
        help="let a trained model drive the robot, watched by the on-line monitor",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl run wall.safetensors --sim --duration 60 --plot figures/\n"
            "scoutctl run wall.safetensors --robot /dev/scout --handover gamepad\n"
            "scoutctl run wall.safetensors --sim --live\n"
            "scoutctl run --model fleet.safetensors --robot /dev/scout   # one in DATA/models/"
        ),
    )
    p.add_argument("model", nargs="?", default=None, help="model bundle from scoutctl train (a path)")
    p.add_argument(
        "--model",
        dest="model_name",
        metavar="NAME",
        default=None,
        help="instead of a path: the model NAME in DATA/models/ (where the fleet installs models; train writes "
        "where its --out says; a run handed to scoutd uses the daemon's models/)",
    )
    add_robot_options(p, world_from_task=True)
    add_live_option(p)
    p.add_argument(
        "--task",
        default=d("task"),
        choices=TASKS,
        help="task, for the metrics and the simulated start pose (default %(default)s)",
    )
    p.add_argument(
        "--duration", type=positive_seconds, default=d("duration"), help="seconds to run (default %(default)s)"
    )
    p.add_argument(
        "--rate", type=rate_hz(WIRE_LIMIT_HZ), default=d("rate"), help="control rate in Hz (default %(default)s)"
    )
    p.add_argument(
        "--on-alert",
        choices=ON_ALERT,
        default=d("on_alert"),
        help="what a monitor alert does: stop the robot (default %(default)s), slow it down, or only log",
    )
    p.add_argument("--requests", default=d("requests"), help="requests log to append to (default DATA/requests.jsonl)")
    p.add_argument(
        "--handover",
        choices=("none", *INPUTS),
        default=d("handover"),
        help="after an alert, hand control to a person (scripted: the simulated demonstrator) and record it",
    )
    p.add_argument(
        "--handover-time",
        type=positive_seconds,
        default=d("handover_time"),
        help="seconds of each hand-over (default %(default)s)",
    )
    p.add_argument(
        "--record", default=d("record"), help="directory for intervention recordings (default DATA/interventions)"
    )
    p.add_argument(
        "--device",
        default=d("device"),
        help="gamepad device path or name for --handover gamepad (default: the first gamepad found)",
    )
    p.add_argument(
        "--page-command",
        default=d("page_command"),
        help="command run on every request (env SCOUT_REQUEST_ID, SCOUT_ALERT_KIND)",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--plot", metavar="DIR", default=None, help="write the trajectory with alert markers as a PNG")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser(
        "requests", help="list the requests for new demonstrations", epilog="example: scoutctl requests --json"
    )
    p.add_argument("--requests", default=None, help="requests log (default DATA/requests.jsonl)")
    p.add_argument("--all", action="store_true", help="closed requests too")
    p.add_argument("--json", action="store_true", help="print the requests as JSON (without the sensor history)")
    p.set_defaults(func=cmd_requests)

    p = sub.add_parser(
        "monitor",
        help="replay a recording through the on-line monitor and list the alerts",
        description="Feed every episode of a recording through the on-line monitor of a trained "
        "model, as if the model were driving, and list where it would have alerted.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl monitor demos/run.mcap --model wall.safetensors"),
    )
    p.add_argument("file", help="recording (.mcap) to replay")
    p.add_argument(
        "--model", required=True, metavar="MODEL", help="model bundle from scoutctl train (its monitor calibration)"
    )
    p.add_argument("--json", action="store_true", help="print the alerts as JSON")
    p.set_defaults(func=cmd_monitor)


def _print_notices(event: JobEvent) -> None:
    if event.kind == "notice":
        print(event.text, file=sys.stderr, flush=True)


def model_argument(args, *, forwarded: bool) -> str:
    """The model of ``scoutctl run``: MODEL (a path) or ``--model NAME``. Handed to scoutd a
    path goes absolute and a NAME goes as it is (the daemon finds it in its own models/)."""
    if (args.model is None) == (args.model_name is None):
        raise CliError(
            "run: give the model as a path (scoutctl run wall.safetensors) or by name (--model NAME), one of them"
        )
    if args.model_name is not None:
        return args.model_name if forwarded else installed_model(layout(args).models, args.model_name)
    return str(Path(args.model).resolve()) if forwarded else args.model


def cmd_run(args) -> int:
    args.model = model_argument(args, forwarded=False)
    request = request_from_args(RunRequest, args)
    # Every output is checked before the robot moves: a run is not repeated to save its plot.
    # One file per run, never over an earlier one: runs are compared side by side.
    if args.plot and Path(args.plot).exists() and not Path(args.plot).is_dir():
        raise OutputRefusedError(f"{args.plot} is a file, not a folder; give --plot a folder for the run's figure")
    plot_path = (
        check_output(
            new_session_path(Path(args.plot), f"run-{Path(args.model).stem}", suffix=".png"),
            "figure",
            inputs=[args.model],
        )
        if args.plot
        else None
    )
    printer = [TickPrinter()] if args.verbose and not args.json else []
    result = run_policy(
        request,
        robot_choice(args),
        data=layout(args),
        tick_listeners=printer,
        listeners=Listeners([CallbackListener(_print_notices)]),
    )
    summary = result.to_json()
    if plot_path is not None:
        summary["plot"] = str(plot_run_result(result, plot_path, args.duration))
    if args.json:
        print(json.dumps(summary, indent=2, default=float))
        return 0
    m, trace, where = result.metrics, result.trace, result.robot
    print(f"ran {args.model} for {args.duration:g} s on {'the emulated robot' if result.simulated else where}")
    print(f"  mean vector difference   {m.mean_vector_difference:8.2f}")
    print(f"  key-sensor std           {m.key_sensor_std:8.2f}")
    print(f"  positional error         {m.positional_error_m:8.3f} m  ({m.positional_error_kind})")
    print(f"  forward progress         {m.progress_m:8.2f} m  {m.failure_text()}{_failure_place(trace, m)}")
    print(f"  collisions               {m.collisions:8d}")
    print(
        f"  alerts                   {m.alerts:8d}"
        + (f"  (requests logged in {result.requests_path})" if m.alerts else "")
    )
    for a in trace.alerts:
        print(f"  alert at t={a['t']:.1f} s: {a['description']}")
    if args.verbose:
        stats = result.loop_stats
        print(
            f"  loop: {stats.ticks} ticks, {stats.late_ticks} late, {stats.link_errors} link errors, "
            f"{stats.reconnects} reconnects, {stats.achieved_rate_hz():.1f} Hz achieved"
        )
        print(f"  link counters: {fmt_counters(result.link_counters)}")
    for i in result.interventions:
        print(f"  intervention recorded: episode {i['episode']} ({i['steps']} steps) for request {i['request_id']}")
    if "plot" in summary:
        print(f"  plot: {summary['plot']}")
    return 0


def _failure_place(trace: Trace, m: RunMetrics) -> str:
    """Where the run stopped making progress: the pose at the start of that window."""
    if m.failure_step is None or m.failure_step >= len(trace.odometry):
        return ""
    truth = trace.truth[m.failure_step]
    if truth is not None:
        return f" at x={truth[0]:+.2f} m y={truth[1]:+.2f} m (true pose, simulation)"
    x, y, _ = trace.odometry[m.failure_step]
    return f" at x={x:+.2f} m y={y:+.2f} m (odometry)"


class TickPrinter:
    """``-v``: one line per control tick (who drove, the command, odometry, nearest sonar)."""

    def on_tick(self, tick: Tick) -> None:
        print(
            f"  tick {tick.index:4d} t={tick.host_monotonic_s:7.2f} s {tick.source:<8} cmd R,L={tick.command} "
            f"{fmt_state(tick.state)}",
            flush=True,
        )


def cmd_requests(args) -> int:
    path = Path(args.requests) if args.requests else layout(args).requests
    read = RequestsLog(path).read(open_only=not args.all)
    entries = read.entries
    note = read.unreadable_note(path)
    if note:
        print(f"scoutctl requests: {note}", file=sys.stderr)
    if args.json:
        print(
            json.dumps(
                [
                    {k: v for k, v in e.items() if k != "sensor_history"}
                    | {"history_steps": len(e.get("sensor_history", []))}
                    for e in entries
                ],
                indent=2,
                default=float,
            )
        )
        return 0
    print(
        f"{len(entries)} {'' if args.all else 'open '}request(s) in {path}"
        f"{'' if path.exists() else ' (no log there yet: nothing has been requested)'}"
    )
    for e in entries:
        pose = e.get("pose") or [float("nan")] * 3
        print(
            f"{e['id']}  {e['status']:6}  {e['kind']:12}  "
            f"pose x={pose[0]:+.2f} y={pose[1]:+.2f}  model={e.get('model')}"
        )
    return 0


def cmd_monitor(args) -> int:
    result = replay_recording(
        MonitorReplayRequest(file=args.file, model=args.model), Listeners([CallbackListener(_print_notices)])
    )
    if args.json:
        print(json.dumps(list(result.alerts), indent=2, default=float))
    else:
        for a in result.alerts:
            print(f"episode {a['episode']} step {a['step']:5d} t={a['t']:8.2f} s  {a['description']}")
        print(f"{len(result.alerts)} alerts in {result.steps} steps")
    return 0
