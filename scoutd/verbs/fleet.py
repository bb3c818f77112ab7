"""``scoutctl fleet status|watch|requests|pull|push``: the workstation's view of every robot.

Owns: those verbs' parser, where the workstation's ``[fleet]`` settings come from (``--config``,
the same ``[fleet]`` schema as ``scoutd.toml``; default ``$SUPERSCOUT_FLEET_CONFIG``, else
``$XDG_CONFIG_HOME/superscout/fleet.toml``), and printing what ``scoutd.fleet.workstation``
returns. Must never: talk to Zenoh itself, change anything on a robot but through
``FleetClient`` (which never deletes), or print a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

from scoutd.fleet.config import settings_from_section
from scoutd.fleet.workstation import FleetClient, RobotRow
from scoutd.outputs import check_output_folder
from scoutd.service.config import ConfigError, load_config
from scoutd.verbs.helpers import CliError, example, layout

#: How long a verb waits for the robots to link to its new session before it answers.
JOIN_WAIT_S = 5.0


def default_config_path() -> Path:
    given = os.environ.get("SUPERSCOUT_FLEET_CONFIG")
    if given:
        return Path(given)
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "superscout" / "fleet.toml"


def add_parser(sub) -> None:
    p = sub.add_parser(
        "fleet",
        help="every robot of the fleet from this workstation: status, events, requests, pull, push, stop",
        description="The workstation's side of the fleet (docs/fleet.md). Its [fleet] section "
        "(the same keys as in scoutd.toml) comes from --config: robot_id names the workstation, "
        "listen is where the robots' connect points.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example(
            "scoutctl fleet status\n"
            "scoutctl fleet pull fleet-data/ && scoutctl train fleet-data/*/*.mcap --out fleet.safetensors\n"
            "scoutctl fleet push fleet.safetensors --all"
        ),
    )
    fsub = p.add_subparsers(dest="fleet_verb", metavar="ACTION", required=True)

    def action(name: str, help_text: str, examples: str) -> argparse.ArgumentParser:
        q = fsub.add_parser(
            name, help=help_text, formatter_class=argparse.RawDescriptionHelpFormatter, epilog=example(examples)
        )
        q.add_argument(
            "--config",
            metavar="PATH",
            default=None,
            help="the workstation's file with a [fleet] section "
            f"(default $SUPERSCOUT_FLEET_CONFIG, else {default_config_path()})",
        )
        q.add_argument(
            "--wait",
            type=float,
            default=JOIN_WAIT_S,
            metavar="S",
            help="seconds to wait at most for the robots to link (default %(default)s)",
        )
        return q

    q = action("status", "one row per robot; stale ones with the time since last heard", "scoutctl fleet status --json")
    q.add_argument("--json", action="store_true", help="print the rows as JSON")
    q.set_defaults(func=cmd_status)

    q = action("watch", "events and requests from every robot as they come (Ctrl-C ends)", "scoutctl fleet watch")
    q.add_argument("--count", type=int, default=None, metavar="N", help="end after N events")
    q.add_argument("--for", dest="for_s", type=float, default=None, metavar="S", help="end after S seconds")
    q.add_argument("--json", action="store_true", help="one JSON object per line")
    q.set_defaults(func=cmd_watch)

    q = action("requests", "open demonstration requests across the fleet", "scoutctl fleet requests --json")
    q.add_argument("--json", action="store_true", help="print the requests as JSON")
    q.set_defaults(func=cmd_requests)

    q = action(
        "pull",
        "fetch every new recording and sidecar into DIR/<robot>/ (resumable, hash-checked)",
        "scoutctl fleet pull fleet-data/\nscoutctl fleet pull fleet-data/ --robot scout-2",
    )
    q.add_argument("dir", metavar="DIR", help="where each robot's files go, in DIR/<robot>/")
    q.add_argument("--robot", action="append", default=None, metavar="R", help="only this robot (repeatable)")
    q.set_defaults(func=cmd_pull)

    q = action(
        "push",
        "install a model on some robots or all; each says installed or refused, and why",
        "scoutctl fleet push fleet.safetensors --all\nscoutctl fleet push fleet.safetensors --robot scout-1",
    )
    q.add_argument("model", metavar="MODEL", help="the model bundle (from scoutctl train)")
    who = q.add_mutually_exclusive_group(required=True)
    who.add_argument("--robot", action="append", metavar="R", help="this robot (repeatable)")
    who.add_argument("--all", action="store_true", help="every robot answering now")
    q.set_defaults(func=cmd_push)

    q = action(
        "stop",
        "stop some robots or all now: each latches its safety stop (`scoutctl reset` on the robot re-arms)",
        "scoutctl fleet stop --all\nscoutctl fleet stop --robot scout-2",
    )
    who = q.add_mutually_exclusive_group(required=True)
    who.add_argument("--robot", action="append", metavar="R", help="this robot (repeatable)")
    who.add_argument("--all", action="store_true", help="every robot heard now")
    q.set_defaults(func=cmd_stop)


def open_client(args: argparse.Namespace) -> FleetClient:
    """The workstation's session, from its --config file.

    Raises:
        CliError: no such file, or a [fleet] section with no endpoints.
    """
    path = Path(args.config) if args.config else default_config_path()
    if not path.is_file():
        raise CliError(
            f"fleet: no workstation config at {path}; write one with a [fleet] section "
            '(e.g. listen = ["tcp/0.0.0.0:7447"], docs/fleet.md) or give --config PATH'
        )
    try:
        section = load_config(path).fleet
    except ConfigError as exc:
        raise CliError(f"fleet: {exc}") from None
    if not section.configured:
        raise CliError(f"fleet: {path}: [fleet] has no listen or connect endpoints; add where the robots meet it")
    return FleetClient(settings_from_section(section), seen_path=layout(args).root / "fleet-seen.json")


def _age(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def fmt_row(row: RobotRow) -> str:
    status = row.status
    model = status.get("model") or {}
    loop = status.get("loop") or {}
    heard = f"STALE, last heard {_age(row.age_s)} ago" if row.stale else "ok"
    battery = status.get("battery_v")
    return (
        f"{row.robot:<16} {heard:<28} mode={status.get('mode')} safety={status.get('safety')} "
        f"battery={'-' if battery is None else f'{battery:.1f} V'} "
        f"loop={loop.get('rate_hz', '-')} Hz late={loop.get('late_ticks', '-')} "
        f"model={model.get('name') or 'none'}" + (f" ({model['sha256'][:12]})" if model.get("sha256") else "")
    )


def cmd_status(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        rows = client.wait_for_robots(args.wait)
    if args.json:
        print(json.dumps([{"robot": r.robot, "age_s": r.age_s, "stale": r.stale, **r.status} for r in rows], indent=2))
        return 0
    if not rows:
        return _no_robot_heard(args)
    for row in rows:
        print(fmt_row(row))
    return 0


def _no_robot_heard(args: argparse.Namespace) -> int:
    """One line on standard error, exit 1: nothing to show is not an empty fleet."""
    print(
        f"scoutctl fleet: no robot heard in {args.wait:g} s; check that the robots and this workstation reach "
        "each other (a [fleet] connect on one side naming a listen on the other) and use the fleet's "
        "credentials (a wrong user or password is not reported, the peers just never meet)",
        file=sys.stderr,
    )
    return 1


def _fmt_event(robot: str, event: dict) -> str:
    when = time.strftime("%H:%M:%S", time.localtime(event.get("unix_s") or time.time()))
    if event.get("channel") == "request":
        return f"{when} {robot:<16} request {event.get('id')} ({event.get('kind')}) model={event.get('model')}"
    detail = event.get("detail") or {}
    text = detail.get("description") or ", ".join(f"{k}={v}" for k, v in sorted(detail.items()) if k != "robot")
    return f"{when} {robot:<16} {event.get('kind')}" + (f": {text}" if text else "")


def cmd_watch(args: argparse.Namespace) -> int:
    done = threading.Event()
    seen = 0
    lock = threading.Lock()

    def show(robot: str, event: dict) -> None:
        nonlocal seen
        with lock:
            if done.is_set():
                return
            line = json.dumps({"robot": robot, **event}, default=str) if args.json else _fmt_event(robot, event)
            print(line, flush=True)
            seen += 1
            if args.count is not None and seen >= args.count:
                done.set()

    with open_client(args) as client:
        client.watch(show)
        rows = client.wait_for_robots(args.wait)
        print(f"watching {len(rows)} robot(s): {', '.join(r.robot for r in rows) or 'none yet'}", file=sys.stderr)
        done.wait(args.for_s)
        done.set()
    return 0


def cmd_requests(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        rows = client.wait_for_robots(args.wait)
        found = client.requests()
    if not rows:
        if args.json:
            print("[]")
        return _no_robot_heard(args)
    if args.json:
        print(json.dumps([{k: v for k, v in r.items() if k != "sensor_history"} for r in found], indent=2))
        return 0
    print(f"{len(found)} open request(s) across the fleet")
    for r in found:
        pose = r.get("pose") or [float("nan")] * 3
        print(
            f"{r['robot']:<16} {r['id']}  {r.get('kind', ''):12}  pose x={pose[0]:+.2f} y={pose[1]:+.2f}  "
            f"model={r.get('model')}"
        )
    return 0


def cmd_pull(args: argparse.Namespace) -> int:
    check_output_folder(args.dir, "DIR")  # one line now, not one per file later
    with open_client(args) as client:
        rows = client.wait_for_robots(args.wait)
        if not any(not r.stale for r in rows):
            raise CliError("fleet pull: no robot answered; check `scoutctl fleet status`")
        report = client.pull(args.dir, robots=args.robot)
    for robot, result in sorted(report.robots.items()):
        for name in result.fetched:
            print(
                f"{robot}: fetched {report.directory / robot / name}" + (" (resumed)" if name in result.resumed else "")
            )
        for name, why in result.failed:
            print(f"{robot}: NOT fetched {name}: {why}")
    print(
        f"{report.fetched} file(s) fetched ({report.bytes_fetched / 1e6:.1f} MB), "
        f"{sum(len(r.skipped) for r in report.robots.values())} already there, {report.failed} left for the next pull"
    )
    return 1 if report.failed else 0


def cmd_push(args: argparse.Namespace) -> int:
    with open_client(args) as client:
        client.wait_for_robots(args.wait)
        results = client.push(args.model, None if args.all else args.robot)
    for result in results:
        print(f"{result.robot}: {'installed' if result.installed else 'REFUSED'}: {result.reason}")
    return 0 if all(r.installed for r in results) else 1


def cmd_stop(args: argparse.Namespace) -> int:
    """Each robot's answer on a line; exit 1 when any did not stop (it did not answer, or
    refused: only the fleet's operators may stop, docs/fleet.md)."""
    with open_client(args) as client:
        rows = client.wait_for_robots(args.wait)
        robots = [r.robot for r in rows if not r.stale] if args.all else list(args.robot)
        if not robots:
            return _no_robot_heard(args)
        answers = {robot: client.command(robot, "stop") for robot in robots}
    for robot, answer in answers.items():
        print(f"{robot}: " + (f"NOT stopped: {answer['error']}" if "error" in answer else str(answer.get("result"))))
    return 1 if any("error" in answer for answer in answers.values()) else 0
