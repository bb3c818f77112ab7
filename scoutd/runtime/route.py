"""A scripted route: timed legs of body velocity, as a command source for the control loop.

Owns: turning a list of (duration, linear m/s, angular rad/s) legs into wheel commands on the
loop's clock. Must never: talk to the robot or bypass the safety layer (it is a source like
any other).
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_proto.state import ScoutState
from firmware_proto.units import twist_to_wheels
from scoutd.runtime.loop import SourceOutput
from scoutd.runtime.safety import WheelCommand


@dataclass(frozen=True)
class Leg:
    name: str
    duration_s: float
    linear_m_s: float
    angular_rad_s: float


class RouteSource:
    """Drives each leg in turn, then commands zero. ``leg_at(t)`` says where it is."""

    def __init__(self, legs: list[Leg]) -> None:
        if not legs:
            raise ValueError("a route needs at least one leg")
        self.legs = legs
        self._start_s: float | None = None

    @property
    def duration_s(self) -> float:
        return sum(leg.duration_s for leg in self.legs)

    def leg_at(self, elapsed_s: float) -> Leg | None:
        for leg in self.legs:
            if elapsed_s < leg.duration_s - 1e-9:
                return leg
            elapsed_s -= leg.duration_s
        return None

    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        if self._start_s is None:
            self._start_s = now_s
        leg = self.leg_at(now_s - self._start_s)
        if leg is None:
            return SourceOutput(WheelCommand(0, 0, "policy"), annotations={"leg": "done"})
        right, left = twist_to_wheels(leg.linear_m_s, leg.angular_rad_s)
        return SourceOutput(WheelCommand(int(right), int(left), "policy"), annotations={"leg": leg.name})
