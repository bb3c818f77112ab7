"""``scoutctl``: the user's front door.

Owns: argument parsing, composing the pieces for each verb (robot, loop, sources, listeners),
the live status line and the one-sentence error messages. Must never: hold logic that belongs
to a layer below (protocol, driver, safety, learning); a verb that grows past wiring gets its
own module.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import textwrap
from collections.abc import Callable

from firmware_proto.errors import ScoutError
from firmware_proto.state import ScoutState

from scoutd.robot import DEFAULT_WORLD, open_robot, sim_url
from scoutd.runtime.loop import ConnectSettings, ControlLoop, Tick
from scoutd.runtime.route import Leg, RouteSource
from scoutd.runtime.safety import SafetyLayer

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2


class CliError(Exception):
    """A user-facing failure: the message is one sentence saying what to do."""


def _add_robot_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("robot")
    g.add_argument("--robot", metavar="URL", help="serial device or pyserial URL of a real robot "
                   "(/dev/ttyS0, /dev/scout, socket://host:port, or an emulator pty such as /tmp/scout)")
    g.add_argument("--sim", action="store_true", help="use the in-process emulated robot (the default when --robot is not given)")
    g.add_argument("--world", default=DEFAULT_WORLD, help="world of the emulated robot: a shipped name or a map file (default %(default)s)")
    g.add_argument("--seed", type=int, default=0, help="seed of the simulation and of anything random (default %(default)s)")
    g.add_argument("--realtime", action="store_true", help="run the emulated robot in real time instead of virtual time")


def _robot_url(args: argparse.Namespace) -> str:
    if args.robot and args.sim:
        raise CliError("give either --robot URL or --sim, not both")
    if args.robot:
        return args.robot
    return sim_url(args.world, seed=args.seed, virtual=not args.realtime)


def _fmt_state(state: ScoutState | None) -> str:
    if state is None:
        return "no state (link down)"
    nearest = min(state.sonar_ranges_in)
    return (f"odometry x={state.x_m:+.3f} m y={state.y_m:+.3f} m heading={math.degrees(state.heading_rad):6.1f} deg "
            f"wheels R={state.right_wheel_speed:+4d} L={state.left_wheel_speed:+4d} (0.1 in/s) "
            f"nearest sonar={nearest} in bumper={state.bumper:#x} battery={state.motor_voltage_v:.2f} V")


# -- drive ----------------------------------------------------------------------------------
DEFAULT_ROUTE = [
    Leg("forward 1 m", 5.0, 0.2, 0.0),
    Leg("turn right 90 deg", math.pi / 2 / 0.5, 0.0, -0.5),
    Leg("forward 0.5 m", 2.5, 0.2, 0.0),
    Leg("settle", 1.0, 0.0, 0.0),
]


def cmd_drive(args: argparse.Namespace) -> int:
    url = _robot_url(args)
    robot = open_robot(url)
    report = []
    try:
        route = RouteSource(DEFAULT_ROUTE)
        loop = ControlLoop(robot.driver, SafetyLayer(), rate_hz=args.rate, clock=robot.clock,
                           connect=ConnectSettings(zero_odometry=True))
        loop.set_source(route)
        last_leg = {"name": None}

        def on_tick(tick: Tick) -> None:
            leg = tick.annotations.get("leg")
            if leg != last_leg["name"]:
                if last_leg["name"] is not None:
                    entry = {"leg": last_leg["name"], "state": tick.state.to_dict() if tick.state else None,
                             "true_pose": robot.true_pose()}
                    report.append(entry)
                    if not args.json:
                        truth = ""
                        if entry["true_pose"]:
                            x, y, h = entry["true_pose"]
                            truth = f"\n    true pose x={x:+.3f} m y={y:+.3f} m heading={math.degrees(h):6.1f} deg"
                        print(f"after {last_leg['name']:<18} {_fmt_state(tick.state)}{truth}")
                last_leg["name"] = leg

        loop.add_listener(type("Printer", (), {"on_tick": staticmethod(on_tick)})())
        if not args.json:
            print(f"driving a {route.duration_s:.1f} s route on {'the emulated robot' if robot.simulated else url}")
        loop.run(duration_s=route.duration_s + 0.5)
        counters = robot.driver.counters
        summary = {"url": url, "simulated": robot.simulated, "legs": report, "ticks": loop.stats.ticks,
                   "late_ticks": loop.stats.late_ticks, "link": counters.__dict__}
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            print(f"{loop.stats.ticks} ticks, {loop.stats.late_ticks} late; link: {counters.frames} replies, "
                  f"{counters.bad_frames} bad frames, {counters.timeouts} timeouts")
    finally:
        robot.close()
    return EXIT_OK


# -- emulator -------------------------------------------------------------------------------
def cmd_emulator(args: argparse.Namespace, rest: list[str]) -> int:
    from sim_backend.pty_server import main as emulator_main

    return emulator_main(rest)


# -- quickstart -----------------------------------------------------------------------------
def cmd_quickstart(args: argparse.Namespace) -> int:
    print("superscout quickstart: the emulated Scout, driven through the real driver and control loop\n")
    args.robot, args.sim, args.json = None, True, False
    return cmd_drive(args)


# -- parser ---------------------------------------------------------------------------------
def _example(text: str) -> str:
    return "example:\n" + textwrap.indent(text.strip(), "  ")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scoutctl", description="Teach a Nomad Super Scout by demonstration and run what it learnt.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=_example("scoutctl quickstart\nscoutctl drive --robot /dev/ttyS0"))
    parser.add_argument("-v", "--verbose", action="store_true", help="log runtime events to standard error")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")

    p = sub.add_parser("quickstart", help="the main job on the emulated robot",
                       formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_example("scoutctl quickstart"))
    p.add_argument("--world", default=DEFAULT_WORLD, help=argparse.SUPPRESS)
    p.add_argument("--seed", type=int, default=0, help="seed of the simulation (default %(default)s)")
    p.add_argument("--rate", type=float, default=10.0, help=argparse.SUPPRESS)
    p.add_argument("--realtime", action="store_true", help="run the emulated robot in real time")
    p.set_defaults(func=cmd_quickstart)

    p = sub.add_parser("drive", help="drive a short scripted route and print state and odometry",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl drive --sim\nscoutctl drive --robot /dev/ttyS0 --json"))
    _add_robot_options(p)
    p.add_argument("--rate", type=float, default=10.0, help="control rate in Hz (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_drive)

    p = sub.add_parser("emulator", help="serve an emulated Scout on a pseudo-terminal", add_help=False,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=_example("scoutctl emulator --world hallway --link /tmp/scout"))
    p.set_defaults(func=cmd_emulator, passthrough=True)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if getattr(args, "passthrough", False):
        return args.func(args, rest)
    if rest:
        parser.error(f"unrecognised arguments: {' '.join(rest)}")
    if args.verb is None:
        parser.print_help()
        return EXIT_USAGE
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s %(message)s")
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return func(args)
    except CliError as exc:
        print(f"scoutctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ScoutError, ValueError, OSError) as exc:
        print(f"scoutctl {args.verb}: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print(f"scoutctl {args.verb}: interrupted; the robot was sent a stop", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
