"""Small helpers shared by the verbs: the robot options, a request from parsed arguments, the
data directory of this invocation, CliError and how a robot's state reads on a terminal.

Owns: those. Must never: grow into a grab bag, or hold what a job does (``scoutd.jobs``);
anything with logic of its own gets its own module.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import textwrap
from typing import Any, TypeVar

from firmware_proto.state import ScoutState
from scoutd.jobs.common import DEFAULT_WORLD_FOR_TASK, RobotChoice
from scoutd.jobs.live import DEFAULT_LIVE, parse_live
from scoutd.jobs.request import JobRequest, RequestError
from scoutd.robot import DEFAULT_WORLD
from scoutd.userdata import DataLayout, data_layout
from scoutd.verbs.arguments import non_negative_int

R = TypeVar("R", bound=JobRequest)


class CliError(Exception):
    """A user-facing failure: the message is one sentence saying what to do."""


def example(text: str) -> str:
    """An ``epilog`` of examples, as every verb's --help ends."""
    return "example:\n" + textwrap.indent(text.strip(), "  ")


def layout(args: argparse.Namespace) -> DataLayout:
    """Where this invocation's default paths are: under --state-dir, or the user data directory."""
    return data_layout(getattr(args, "state_dir", None))


def request_from_args(cls: type[R], args: argparse.Namespace, **given: Any) -> R:
    """``cls`` built from the parsed options named as its fields (and ``given`` over them)."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if hasattr(args, f.name)}
    return cls(**{**values, **given})


def add_robot_options(p: argparse.ArgumentParser, *, world_from_task: bool = False) -> None:
    """The robot group; ``world_from_task``: the verb's --world defaults to its task's world."""
    g = p.add_argument_group("robot")
    g.add_argument(
        "--robot",
        metavar="URL",
        help="serial device or pyserial URL of a real robot "
        "(/dev/ttyS0, /dev/scout, socket://host:port, or an emulator pty such as /tmp/scout)",
    )
    g.add_argument(
        "--sim", action="store_true", help="use the in-process emulated robot (the default when --robot is not given)"
    )
    world_default = (
        ", ".join(f"{w} for {t}" for t, w in DEFAULT_WORLD_FOR_TASK.items()) if world_from_task else DEFAULT_WORLD
    )
    g.add_argument(
        "--world",
        default=None,  # None: not given (RobotChoice.world_for chooses; a real robot refuses one)
        help=f"world of the emulated robot: a shipped name or a map file (default {world_default})",
    )
    g.add_argument(
        "--seed",
        type=non_negative_int,
        default=RobotChoice.default("seed"),
        help="seed of the simulation and of anything random (default %(default)s)",
    )
    g.add_argument(
        "--realtime", action="store_true", help="run the emulated robot in real time instead of virtual time"
    )
    g.add_argument(
        "--drive",
        choices=("serial", "odrive-can"),
        default=RobotChoice.default("drive"),
        help="what drives the wheels: the Scout controller (serial, default) or ODrive CAN controllers "
        "of a retrofitted Scout (odrive-can; with --sim the emulator gets emulated ones)",
    )


def _live_address(text: str) -> str:
    try:
        parse_live(text)
    except RequestError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None
    return text


def add_live_option(p: argparse.ArgumentParser) -> None:
    """``--live [ADDR:PORT]``: serve the Foxglove live view from this process."""
    p.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_LIVE,
        default=None,
        type=_live_address,
        metavar="ADDR:PORT",
        help=f"serve the Foxglove live view while it runs (bare: {DEFAULT_LIVE}, this computer only; "
        "another address exposes it, unauthenticated, to that network; port 0 picks a free one). "
        "Open it with docs/foxglove-layout.json; a simulated robot then moves in real time",
    )


def robot_choice(args: argparse.Namespace) -> RobotChoice:
    return request_from_args(RobotChoice, args)


# -- how a robot's state reads on a terminal ---------------------------------------------------
def heading_deg(heading_rad: float) -> float:
    """A heading as people read it next to another: degrees in -180..180, counter-clockwise positive."""
    return math.degrees(math.remainder(heading_rad, 2.0 * math.pi))


def fmt_pose(x_m: float, y_m: float, heading_rad: float) -> str:
    return f"x={x_m:+.3f} m y={y_m:+.3f} m heading={heading_deg(heading_rad):+6.1f} deg"


def fmt_state(state: ScoutState | None) -> str:
    if state is None:
        return "no state (link down)"
    nearest = min(state.sonar_ranges_in)
    return (
        f"odometry {fmt_pose(state.x_m, state.y_m, state.heading_rad)} "
        f"wheels R={state.right_wheel_speed:+4d} L={state.left_wheel_speed:+4d} (0.1 in/s) "
        f"nearest sonar={nearest} in bumper={state.bumper:#x} battery={state.motor_voltage_v:.2f} V"
    )


def fmt_counters(counters) -> str:
    return ", ".join(f"{name.replace('_', ' ')} {value}" for name, value in vars(counters).items())
