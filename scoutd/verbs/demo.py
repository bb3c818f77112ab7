"""``scoutctl demo`` and ``scoutctl demos``: recording demonstrations, and the recordings kept.

Owns: those verbs' parsers, the live status line, printing a session's episodes, and the
listing, showing, plotting, export, import and recovery of recordings. Must never: set up a
session itself (``scoutd.jobs.demo`` does) or rewrite a recording.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from firmware_proto.errors import ScoutError
from scoutd.jobs.common import BROWSER_INPUT, INPUTS, TASKS
from scoutd.jobs.demo import DemoRequest, SessionInterrupted, record_demonstrations
from scoutd.jobs.events import CallbackListener, JobEvent, Listeners
from scoutd.outputs import check_output, check_output_parent
from scoutd.runtime.loop import WIRE_LIMIT_HZ
from scoutd.verbs.arguments import (
    non_negative_seconds,
    positive_int,
    positive_seconds,
    rate_hz,
)
from scoutd.verbs.helpers import (
    CliError,
    add_live_option,
    add_robot_options,
    example,
    layout,
    request_from_args,
    robot_choice,
)


def add_parser(sub) -> None:
    d = DemoRequest.default
    p = sub.add_parser(
        "demo",
        help="record demonstrations (a person with a gamepad or keyboard, or the scripted demonstrator in simulation)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl demo --sim --task wall-follow-left --episodes 3\n"
            "scoutctl demo --robot /dev/scout --input gamepad --episodes 5 --out ~/demos\n"
            "scoutctl demo --sim --input foxglove --live 127.0.0.1:8765"
        ),
    )
    add_robot_options(p, world_from_task=True)
    add_live_option(p)
    p.add_argument("--task", default=d("task"), choices=TASKS, help="what is demonstrated (default %(default)s)")
    p.add_argument(
        "--input",
        choices=(*INPUTS, BROWSER_INPUT),
        default=d("input"),
        help="who drives: scripted (simulation default), gamepad (robot default), keyboard, or "
        f"{BROWSER_INPUT} (Foxglove's Teleop panel through the live view: implies --live and "
        "allows teleop from it)",
    )
    p.add_argument(
        "--device", default=d("device"), help="gamepad device path or name (default: the first gamepad found)"
    )
    p.add_argument(
        "--episodes", type=positive_int, default=d("episodes"), help="number of episodes (default %(default)s)"
    )
    p.add_argument(
        "--episode-time",
        type=positive_seconds,
        default=d("episode_time"),
        help="seconds per episode (default %(default)s)",
    )
    p.add_argument(
        "--reset-time",
        type=non_negative_seconds,
        default=d("reset_time"),
        help="seconds between episodes to reposition the robot (default %(default)s)",
    )
    p.add_argument(
        "--rate", type=rate_hz(WIRE_LIMIT_HZ), default=d("rate"), help="control rate in Hz (default %(default)s)"
    )
    p.add_argument("--out", default=d("out"), help="directory for the session file (default DATA/demos)")
    p.add_argument("--json", action="store_true", help="print the session summary as JSON")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser(
        "demos",
        help="list, show, plot, export, import and recover recorded demonstrations",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl demos list demos/\nscoutctl demos show demos/x.mcap --json\n"
            "scoutctl demos export demos/x.mcap --csv x.csv\nscoutctl demos import x.csv --out y.mcap\n"
            "scoutctl demos recover demos/x.mcap"
        ),
    )
    dsub = p.add_subparsers(dest="demos_verb", metavar="ACTION", required=True)
    q = dsub.add_parser(
        "list",
        help="recordings in a directory",
        description="List the recordings (.mcap) in a directory with their episodes and steps. "
        "A file that cannot be read is named on stderr with the reason and skipped.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl demos list\nscoutctl demos list ~/demos --json"),
    )
    q.add_argument("dir", nargs="?", default=None, help="directory of recordings (default DATA/demos)")
    q.add_argument(
        "--strict",
        action="store_true",
        help="exit 1 when any file cannot be read (by default it is named on stderr and skipped)",
    )
    q.add_argument("--json", action="store_true", help="print the listing as JSON (unreadable files included)")
    q = dsub.add_parser(
        "show",
        help="episodes, steps, durations, rates and events of a recording",
        description="Summarise one recording: every episode with its status, steps, duration, "
        "achieved rate, late ticks and safety events. A torn file is read up to the "
        "tear and nothing is written.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl demos show demos/x.mcap\nscoutctl demos show demos/x.mcap --json"),
    )
    q.add_argument("file", help="recording (.mcap)")
    q.add_argument("--json", action="store_true", help="print the summary as JSON")
    q = dsub.add_parser(
        "recover",
        help="write the readable part of a torn recording as a complete copy beside it",
        description="Write every intact record of a torn recording (a crash or power loss cut it) "
        "to a copy beside it, complete with its index (x.mcap: x.recovered.mcap); the original is kept. "
        "An earlier recovered copy of the same file is rewritten; any other file at that name is never "
        "replaced (move it away first).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl demos recover demos/x.mcap"),
    )
    q.add_argument(
        "file",
        help="a recording a crash or power loss cut (the original is kept); the copy of x.mcap is x.recovered.mcap",
    )
    q = dsub.add_parser(
        "plot",
        help="trajectory, sonar traces and commands as a PNG",
        description="Draw a recording: the trajectory of every episode, sonar traces and commands.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl demos plot demos/x.mcap --out figures/x.png"),
    )
    q.add_argument("file", help="recording (.mcap)")
    q.add_argument("--out", metavar="PNG", default=None, help="PNG path (default: the recording's name with .png)")
    q = dsub.add_parser(
        "export",
        help="write a recording as CSV (format in the README), or as a copy Foxglove draws",
        description="Write every step of a recording as one CSV row (columns in the README), or "
        "(--foxglove) a copy with the standard Foxglove channels added, for a recording "
        "made before they existed (open it with docs/foxglove-layout.json).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl demos export demos/x.mcap --csv x.csv\n"
            "scoutctl demos export demos/old.mcap --foxglove old-foxglove.mcap"
        ),
    )
    q.add_argument("file", help="recording (.mcap)")
    what = q.add_mutually_exclusive_group(required=True)
    what.add_argument("--csv", metavar="CSV", help="CSV file to write")
    what.add_argument("--foxglove", metavar="OUT.mcap", help="recording to write, with the standard Foxglove channels")
    q.add_argument(
        "--force",
        action="store_true",
        help="replace an earlier export at --csv or --foxglove (never a recorded session; a replaced "
        "recording's selection sidecar is removed)",
    )
    q = dsub.add_parser(
        "import",
        help="turn a CSV (format in the README) into a recording",
        description="Turn a CSV of demonstration steps (columns in the README) into a recording "
        "that filter and train read like any other.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl demos import x.csv --out demos/x.mcap"),
    )
    q.add_argument("csv", help="CSV file to read")
    q.add_argument("--out", required=True, metavar="MCAP", help="recording to write")
    q.add_argument(
        "--force",
        action="store_true",
        help="replace an earlier imported recording at --out (never a recorded session; its selection "
        "sidecar is removed)",
    )
    p.set_defaults(func=cmd_demos)


class StatusLine:
    """One updating line on a terminal; silent when standard error is not a terminal."""

    def __init__(self, stream=None, enabled: bool | None = None) -> None:
        # standard error as it is now, not as it was when this module was imported
        self.stream = stream = sys.stderr if stream is None else stream
        self.enabled = stream.isatty() if enabled is None else enabled
        self._last = 0.0

    def __call__(self, text: str) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1:
            return
        self._last = now
        self.stream.write("\r" + text[:160].ljust(160))
        self.stream.flush()

    def done(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def cmd_demo(args: argparse.Namespace) -> int:
    request = request_from_args(DemoRequest, args)
    status = StatusLine()
    summary_lines: list[str] = []

    def on_event(event: JobEvent) -> None:
        if event.kind == "progress":
            status(event.text)
        elif event.kind == "notice":
            print(event.text, file=sys.stderr, flush=True)
        elif event.kind == "episode":
            summary_lines.append(event.text)

    configuration = {k: v for k, v in vars(args).items() if k != "func"}
    try:
        try:
            result = record_demonstrations(
                request,
                robot_choice(args),
                data=layout(args),
                configuration=configuration,
                listeners=Listeners([CallbackListener(on_event)]),
            )
        finally:
            status.done()
    except SessionInterrupted as cut:
        cut_short = [r for r in cut.reports if r.status == "interrupted"]
        marked = "".join(f"; episode {r.episode} ({r.steps} steps) is marked interrupted" for r in cut_short)
        print(f"scoutctl demo: interrupted; the robot was stopped and {cut.path} closed{marked}", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        for line in summary_lines:
            print(line)
        print(f"recorded {result.file}")
    return 0


# -- demos ----------------------------------------------------------------------------------
def _torn_note(s: dict) -> str:
    """How ``demos show``/``list`` say a file is torn, and where its complete copy is."""
    if not s["torn"]:
        return ""
    copy = (
        f"; recovered copy: {s['recovered_path']}"
        if s["recovered_path"]
        else f"; `scoutctl demos recover {s['path']}` writes a complete copy"
    )
    return f" (torn at byte {s['torn_at_byte']}: a crash cut it; {s['totals']['steps']} steps readable{copy})"


def _episode_counts(s: dict) -> str:
    t = s["totals"]
    cut = [
        f"{t[key]} {word}"
        for key, word in (("interrupted_episodes", "interrupted"), ("discarded_episodes", "discarded"))
        if t[key]
    ]
    return f"{t['episodes']} episodes" + (f" ({', '.join(cut)})" if cut else "")


def cmd_demos(args: argparse.Namespace) -> int:
    from scoutd.runtime import recording

    if args.demos_verb == "list":
        directory = Path(args.dir) if args.dir else layout(args).demos
        if not args.dir and not directory.exists():
            # a fresh data folder: nothing recorded yet is not an error
            if args.json:
                print(json.dumps({"dir": str(directory), "recordings": [], "unreadable": []}))
            else:
                print(f"{directory}: no recordings yet; record some with `scoutctl demo` (or `scoutctl quickstart`)")
            return 0
        paths = recording.list_recordings(directory)
        listed, unreadable = [], []
        for p in paths:
            try:
                listed.append(recording.summarize(p))
            except (ScoutError, OSError) as exc:
                unreadable.append({"path": str(p), "error": str(exc)})
                print(f"scoutctl demos list: skipped {exc}", file=sys.stderr)
        if args.json:
            print(
                json.dumps(
                    {
                        "dir": str(directory),
                        "recordings": [
                            {
                                "path": s["path"],
                                "episodes": s["totals"]["episodes"],
                                "steps": s["totals"]["steps"],
                                "interrupted_episodes": s["totals"]["interrupted_episodes"],
                                "discarded_episodes": s["totals"]["discarded_episodes"],
                                "torn": s["torn"],
                                "live": s["live"],
                                "task": s["session"].get("task"),
                            }
                            for s in listed
                        ],
                        "unreadable": unreadable,
                    },
                    indent=2,
                )
            )
        else:
            for s in listed:
                print(
                    f"{s['path']}  {_episode_counts(s)}  {s['totals']['steps']} steps"
                    f"{'  (being recorded)' if s['live'] else ''}{_torn_note(s)}"
                )
            if not paths:
                print(f"no recordings in {directory}")
        if unreadable and args.strict:
            return 1
    elif args.demos_verb == "show":
        s = recording.summarize(args.file)
        if args.json:
            print(json.dumps(s, indent=2, default=str))
        else:
            print(f"{args.file}: {_episode_counts(s)}, {s['totals'].get('steps', 0)} steps{_torn_note(s)}")
            for e in s["episodes"]:
                print(
                    f"  episode {e['episode']}: {e['status']}, {e['steps']} steps, "
                    f"{e.get('duration_s') or 0:.1f} s, {e.get('achieved_rate_hz') or 0:.1f} Hz achieved, "
                    f"{e.get('late_ticks') or 0} late ticks, {e.get('safety_events') or 0} safety events, "
                    f"tags {e.get('tags', [])}"
                )
            if s["events_by_kind"]:
                print("  events: " + ", ".join(f"{k} x{n}" for k, n in sorted(s["events_by_kind"].items())))
    elif args.demos_verb == "plot":
        from scoutd.runtime.demo_plots import plot_demo

        if args.out and Path(args.out).suffix.lower() != ".png":
            raise CliError(f"--out {args.out}: the figure is a PNG image; name it .png")
        out = check_output(args.out or Path(args.file).with_suffix(".png"), "figure", inputs=[args.file])
        check_output_parent(out, "--out")
        plot_demo(args.file, out)
        print(f"wrote {out}")
    elif args.demos_verb == "export" and args.foxglove:
        added = recording.export_foxglove(args.file, args.foxglove, force=args.force)
        print(
            f"wrote {args.foxglove}"
            + (
                f" with {added} standard Foxglove messages added"
                if added
                else " (the recording already had the standard Foxglove channels)"
            )
        )
    elif args.demos_verb == "export":
        rows = recording.export_csv(args.file, args.csv, force=args.force)
        print(f"wrote {rows} rows to {args.csv}")
    elif args.demos_verb == "import":
        out = recording.import_csv(args.csv, args.out, force=args.force)
        print(f"wrote {out}")
    elif args.demos_verb == "recover":
        rec = recording.recover_recording(args.file)
        steps = sum(len(e.steps) for e in rec.usable_episodes())
        print(
            f"recovered {steps} steps of {args.file} (torn at byte {rec.torn_at}) into {rec.recovered_path}; "
            f"the original is kept as it was"
        )
    return 0
