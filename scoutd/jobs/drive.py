"""The drive job: a short scripted route on any robot, with the state after each leg.

Owns: ``DEFAULT_ROUTE``, ``DriveRequest``, ``run_drive`` and ``DriveResult``. Must never: print,
or drive outside the control loop and its safety layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from scoutd.jobs.common import RobotChoice, own_loop
from scoutd.jobs.events import Listeners
from scoutd.jobs.live import check_live, live_robot_choice, open_live_view
from scoutd.jobs.request import JobRequest, check_rate
from scoutd.runtime.loop import WIRE_LIMIT_HZ, Tick
from scoutd.runtime.route import Leg, RouteSource

DEFAULT_ROUTE = (
    Leg("forward 1 m", 5.0, 0.2, 0.0),
    Leg("turn right 90 deg", math.pi / 2 / 0.5, 0.0, -0.5),
    Leg("forward 0.5 m", 2.5, 0.2, 0.0),
    Leg("settle", 1.0, 0.0, 0.0),
)


@dataclass(frozen=True)
class DriveRequest(JobRequest):
    rate: float = 10.0
    #: ADDR:PORT to serve the Foxglove live view on (None: no live view).
    live: str | None = None

    def validate(self) -> None:
        check_rate("rate", self.rate, WIRE_LIMIT_HZ)
        check_live(self.live)


@dataclass(frozen=True)
class DriveResult:
    url: str
    simulated: bool
    #: Per leg: its name, the state when it ended (odometry frame) and the true pose (simulation).
    legs: tuple[dict, ...]
    ticks: int
    late_ticks: int
    link_counters: Any

    def to_json(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "simulated": self.simulated,
            "legs": list(self.legs),
            "ticks": self.ticks,
            "late_ticks": self.late_ticks,
            "link": dict(self.link_counters.__dict__),
        }


class _LegWatcher:
    """Emits a ``leg`` event each time the route moves on (its detail holds the state snapshot)."""

    def __init__(self, robot, listeners: Listeners) -> None:
        self.robot = robot
        self.listeners = listeners
        self.legs: list[dict] = []
        self._leg: str | None = None

    def on_tick(self, tick: Tick) -> None:
        leg = tick.annotations.get("leg")
        if leg == self._leg:
            return
        if self._leg is not None:
            entry = {
                "leg": self._leg,
                "state": tick.state.to_dict() if tick.state else None,
                "true_pose": self.robot.true_pose(),
            }
            self.legs.append(entry)
            self.listeners.emit(
                "leg", f"after {self._leg}", leg=self._leg, state=tick.state, true_pose=entry["true_pose"]
            )
        self._leg = leg


def run_drive(
    request: DriveRequest, choice: RobotChoice, *, listeners: Listeners | None = None, tick_listeners=()
) -> DriveResult:
    """Drive DEFAULT_ROUTE on the chosen robot (odometry zeroed where the route starts).

    Raises:
        LiveViewError: ``request.live`` cannot be served (before the robot moves).
    """
    from scoutd.robot import open_robot

    listeners = listeners or Listeners()
    choice = live_robot_choice(choice, request.live)
    url = choice.url()
    robot = open_robot(url)
    view = None
    try:
        if request.live is not None:
            view = open_live_view(request.live, robot, listeners=listeners)
        route = RouteSource(list(DEFAULT_ROUTE))
        loop = own_loop(robot, request.rate, (*tick_listeners, *([view] if view is not None else [])))
        loop.set_source(route)
        watcher = _LegWatcher(robot, listeners)
        loop.add_listener(watcher)
        listeners.emit(
            "started",
            f"driving a {route.duration_s:.1f} s route on {'the emulated robot' if robot.simulated else url}",
            duration_s=route.duration_s,
        )
        loop.run(duration_s=route.duration_s + 0.5)
        return DriveResult(
            url, robot.simulated, tuple(watcher.legs), loop.stats.ticks, loop.stats.late_ticks, robot.driver.counters
        )
    finally:
        if view is not None:
            view.stop()
        robot.close()
