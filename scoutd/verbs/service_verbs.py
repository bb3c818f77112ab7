"""``scoutctl status | watch | stop | reset | stop-robot``, and handing demo/train/run to a
running daemon.

Owns: the client side of the control socket for people (printing status and events, one-line
errors when no daemon runs) and ``stop-robot``, the last-resort stop that talks to the robot
directly (systemd's ExecStopPost runs it after the daemon is gone). Must never: move the robot.
"""

from __future__ import annotations

import json
import os
import sys

from scoutd.service.control_client import (
    ControlClient,
    ControlClientError,
    DaemonNotRunningError,
)
from scoutd.service.control_socket import DEFAULT_SOCKET_PATH

EXIT_NO_DAEMON = 3


def add_parser(sub) -> None:
    import argparse

    from scoutd.verbs.arguments import non_negative_int
    from scoutd.verbs.helpers import example

    p = sub.add_parser("status", help="what the daemon is doing", epilog="example: scoutctl status --json")
    p.add_argument("--json", action="store_true", help="print the daemon's status as JSON")
    p.set_defaults(func=cmd_status)
    p = sub.add_parser(
        "watch", help="follow the daemon's events live (alerts, safety, ticks)", epilog="example: scoutctl watch"
    )
    p.add_argument("--json", action="store_true", help="print each event as one JSON line")
    p.add_argument(
        "--count", type=non_negative_int, default=0, help="stop after this many events (default: until Ctrl-C)"
    )
    p.set_defaults(func=cmd_watch)
    p = sub.add_parser(
        "stop",
        help="stop the robot now (always allowed, always first)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=example("scoutctl stop\nscoutctl stop --robot /dev/scout"),
    )
    p.add_argument("--robot", default=None, metavar="URL", help="with no daemon running: stop this robot directly")
    p.set_defaults(func=cmd_stop)
    p = sub.add_parser(
        "reset",
        help="re-arm after a latched stop (bumper, e-stop, link loss, operator)",
        epilog="example: scoutctl reset",
    )
    p.set_defaults(func=cmd_reset)
    p = sub.add_parser(
        "stop-robot",
        help="send zero speed and ST straight to the controller (no daemon)",
        epilog="example: scoutctl stop-robot --robot /dev/scout",
    )
    robot = p.add_mutually_exclusive_group(required=True)
    robot.add_argument("--robot", metavar="URL", help="serial device or pyserial URL of the robot to stop")
    # this option's old name, kept so unit files and habits still work
    robot.add_argument("--device", dest="robot", help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_stop_robot)


def socket_path(args) -> str:
    return getattr(args, "socket", None) or os.environ.get("SCOUTD_SOCKET") or DEFAULT_SOCKET_PATH


def daemon_available(path: str) -> bool:
    """True when a daemon answers on ``path`` (a quick ping)."""
    if not os.path.exists(path):
        return False
    try:
        with ControlClient(path, timeout_s=1.0) as client:
            client.request("ping")
        return True
    except ControlClientError:
        return False


def no_daemon(path: str, what_then: str) -> int:
    """The one answer of status, watch, stop and reset when no daemon runs: on standard error,
    exit 3."""
    print(f"scoutctl: no scoutd on {path}; {what_then}", file=sys.stderr)
    return EXIT_NO_DAEMON


def cmd_status(args) -> int:
    path = socket_path(args)
    try:
        with ControlClient(path) as client:
            status = client.request("status")
    except DaemonNotRunningError:
        if args.json:
            print(json.dumps({"running": False, "socket": path}))
        return no_daemon(
            path, "scoutctl runs demo/train/run in-process (on the emulated robot unless --robot is given)"
        )
    if args.json:
        print(json.dumps(status, indent=2, default=str))
        return 0
    print(f"scoutd (pid {status['pid']}): {status['status']}")
    print(f"  mode {status['mode']}, robot {status['robot']}, safety {status['latched'] or 'armed'}")
    if status.get("loop"):
        loop = status["loop"]
        print(
            f"  loop {loop['rate_hz']} Hz, {loop['ticks']} ticks, {loop['late_ticks']} late, "
            f"{loop['link_errors']} link errors, {loop['reconnects']} reconnects"
        )
        print(
            f"  link: {loop['resends_per_min']} resends in the last minute (a rising count is a failing "
            f"cable), {loop['stale_recovered']} stale stretches ridden out"
        )
    if status.get("job"):
        print(f"  job: {status['job']['kind']} {status['job']['args']}")
    if status.get("seat"):
        print(f"  driver's seat: {status['seat']}")
    live = status.get("live")
    if live:
        print(f"  live view: {live['url']} (teleop {'allowed' if live['teleop'] else 'off'}, {live['rate_hz']} Hz)")
    fleet = status.get("fleet")
    if fleet and fleet.get("error"):
        print(f"  fleet: NOT joined ({fleet['error']}); the robot runs without it")
    elif fleet:
        print(f"  fleet: joined as {fleet['robot']}, {fleet['published']} published, {fleet['dropped']} dropped")
    return 0


def cmd_watch(args) -> int:
    path = socket_path(args)
    client = ControlClient(path)
    try:
        stream = client.subscribe(timeout_s=None)
    except DaemonNotRunningError:
        return no_daemon(path, "start it with systemctl start scoutd; there is nothing to watch")
    n = 0
    try:
        for n, event in enumerate(stream, start=1):
            print(
                json.dumps(event, default=str)
                if args.json
                else f"{event['event']:>16}  " + " ".join(f"{k}={v}" for k, v in event.items() if k != "event"),
                flush=True,
            )
            if args.count and n >= args.count:
                return 0
    except KeyboardInterrupt:
        return 0
    finally:
        stream.close()
    print(
        f"scoutctl watch: scoutd on {path} closed the connection after {n} event(s): it stopped or restarted "
        "(systemctl status scoutd)",
        file=sys.stderr,
    )
    return 1


def cmd_stop(args) -> int:
    path = socket_path(args)
    try:
        with ControlClient(path, timeout_s=2.0) as client:
            result = client.request("stop")
    except DaemonNotRunningError:
        if getattr(args, "robot", None):
            return stop_robot(args.robot)
        return no_daemon(path, "to stop a robot directly: scoutctl stop-robot --robot /dev/scout")
    if result.get("latched") is None:
        print("stop sent; scoutd has no robot connected yet, so nothing was moving")
        return 0
    print(f"stopped; safety latched ({result['latched']}): `scoutctl reset` re-arms")
    return 0


def cmd_reset(args) -> int:
    path = socket_path(args)
    try:
        with ControlClient(path) as client:
            result = client.request("reset")
    except DaemonNotRunningError:
        return no_daemon(path, "there is nothing to re-arm; a robot stopped by stop-robot needs no reset")
    print(f"re-armed; safety {result.get('latched') or 'armed'}")
    return 0


def stop_robot(device: str) -> int:
    """Send zero speed and ST straight to the controller (no daemon involved)."""
    from drivers.scout import ReplyTimeouts, ScoutDriver

    with ScoutDriver.open(device, watchdog_s=None, timeouts=ReplyTimeouts(default_s=0.5)) as driver:
        driver.drive_wheels(0, 0)
        driver.stop()
    print(f"sent zero speed and ST to {device}")
    return 0


def cmd_stop_robot(args) -> int:
    return stop_robot(args.robot)


def forward_to_daemon(verb: str, payload: dict, path: str) -> int:
    """Run ``verb`` inside the daemon and print its result."""
    with ControlClient(path, timeout_s=None) as client:
        result = client.call(verb, payload, timeout_s=None)
    print(json.dumps(result, indent=2, default=str))
    return 0


def forward_demo_with_keyboard(payload: dict, path: str) -> int:
    """A demonstration driven from this terminal: hold the driver's seat, send the keyboard's
    stick state ~20 times a second, and let the daemon record. Releasing the seat (Ctrl-C,
    a closed SSH session) stops the robot."""
    import threading
    import time

    from drivers.keyboard import KEY_HELP, TerminalKeyboard

    seat = ControlClient(path, timeout_s=5.0)
    seat.request("seat", action="acquire")
    done = threading.Event()
    result: dict = {}

    def record() -> None:
        try:
            with ControlClient(path, timeout_s=None) as client:
                result["value"] = client.call("demo", {**payload, "input": "socket"}, timeout_s=None)
        except ControlClientError as exc:
            result["error"] = str(exc)
        finally:
            done.set()

    worker = threading.Thread(target=record, daemon=True)
    worker.start()
    try:
        with TerminalKeyboard() as keyboard:
            print(KEY_HELP, file=sys.stderr, flush=True)
            while not done.is_set():
                js = keyboard.read()
                seat.request(
                    "teleop",
                    forward=js.forward,
                    turn=js.turn,
                    deadman=js.deadman,
                    turbo=js.turbo,
                    buttons=sorted(js.buttons),
                )
                time.sleep(0.05)
    except KeyboardInterrupt:
        seat.request("stop")
    finally:
        seat.close()  # releases the seat: the daemon stops the robot
        done.wait(5.0)
    if "error" in result:
        raise ControlClientError(result["error"])
    print(json.dumps(result.get("value"), indent=2, default=str))
    return 0
