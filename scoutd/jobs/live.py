"""The live view of a job: ``--live [ADDR:PORT]`` checked, and the view opened for a robot.

Owns: ``DEFAULT_LIVE`` (what a bare ``--live`` means), ``parse_live`` and ``check_live`` (the
one check of a request's ``live`` field), ``live_robot_choice`` (a simulated job with a live
view runs in real time, so a viewer can follow it) and ``open_live_view`` (the view of one
robot: the world scene and the true pose in simulation, teleop only when asked). Must never:
print, run the loop, or choose an address the user did not give (a bare ``--live`` is
127.0.0.1; any other address is the user's explicit choice).
"""

from __future__ import annotations

import ipaddress
from dataclasses import replace

from scoutd.jobs.request import RequestError
from scoutd.live.server import DEFAULT_ADDRESS, DEFAULT_PORT, DEFAULT_RATE_HZ, LiveView

#: A bare ``--live``: this computer only (reach it from another one through an SSH tunnel).
DEFAULT_LIVE = f"{DEFAULT_ADDRESS}:{DEFAULT_PORT}"
OPTION = "--live"


def parse_live(text: str) -> tuple[str, int]:
    """``"127.0.0.1:8765"`` -> ``("127.0.0.1", 8765)``; port 0 picks a free one.

    Raises:
        RequestError: not an IP address and a port 0..65535.
    """
    address, sep, port_text = str(text).rpartition(":")
    address = address.strip("[]")  # [::1]:8765
    try:
        ipaddress.ip_address(address)
        port = int(port_text)
    except ValueError:
        port = -1
    if not sep or not 0 <= port <= 65535:
        raise RequestError(
            OPTION,
            f"must be ADDR:PORT with an IP address and a port 0..65535, such as "
            f"{DEFAULT_LIVE} (this computer only), got {text!r}",
        )
    return address, port


def check_live(value: str | None) -> None:
    """What a request's ``live`` field validates with (None: no live view)."""
    if value is not None:
        parse_live(value)


def live_robot_choice(choice, live: str | None):
    """``choice`` in real time when a live view watches the emulated robot (a viewer follows
    the robot at the speed it would move); unchanged otherwise."""
    if live is None or choice.robot or choice.realtime:
        return choice
    return replace(choice, realtime=True)


def open_live_view(
    live: str, robot, *, task: str | None = None, allow_teleop: bool = False, listeners=None
) -> LiveView:
    """A started ``LiveView`` of ``robot`` at ``live`` (ADDR:PORT): a job's ``--live``.

    Raises:
        RequestError: ``live`` is not ADDR:PORT. LiveViewError: see ``start_live_view``.
    """
    address, port = parse_live(live)
    return start_live_view(robot, address, port, task=task, allow_teleop=allow_teleop, listeners=listeners)


def start_live_view(
    robot,
    address: str,
    port: int,
    *,
    task: str | None = None,
    allow_teleop: bool = False,
    rate_hz: float | None = None,
    teleop_mapping=None,
    seat_keeper=None,
    listeners=None,
    name: str = "scoutctl",
) -> LiveView:
    """A started ``LiveView`` of ``robot`` on ``address:port``. In simulation it draws the
    emulator's world with ``task``'s ideal path, and the true pose. ``listeners`` are told its
    address (a ``notice``). ``rate_hz``: how often a viewer is sent the moving channels (None:
    the live view's default).

    Raises:
        LiveViewError: it cannot listen there (one line naming the address and what to do);
        nothing has moved the robot.
    """
    from scoutd.live.channels import WorldScene

    scene = true_pose = None
    if robot.simulated:
        true_pose = robot.true_pose
        scene = WorldScene.of(robot.sim.robot.world, task)
    view = LiveView(
        address,
        port,
        allow_teleop,
        world=scene,
        true_pose=true_pose,
        teleop_mapping=teleop_mapping,
        seat_keeper=seat_keeper,
        name=name,
        rate_hz=DEFAULT_RATE_HZ if rate_hz is None else rate_hz,
    ).start()
    if listeners is not None:
        exposed = (
            ""
            if ipaddress.ip_address(view.address).is_loopback
            else " (reachable from the network, without authentication)"
        )
        listeners.emit(
            "notice",
            f"live view on {view.url}{exposed}: open it in Foxglove with the layout "
            f"docs/foxglove-layout.json" + ("; teleop from the browser is on" if allow_teleop else ""),
            live_url=view.url,
        )
    return view
