"""Driving from the browser: Foxglove's Teleop panel as one more command source.

Owns: ``BrowserTeleop``, the command source fed by velocity messages that a Foxglove client
publishes over the live view (client-publish, JSON ``geometry_msgs/Twist``-like:
``linear.x`` m/s and ``angular.z`` rad/s counter-clockwise); the seat (the first client that
publishes a command holds it until it leaves, every other client's commands are refused; with a
``SeatKeeper``, such as the daemon's control socket, the seat is the one every driver shares,
so a browser does not get it while a socket client holds it, nor the other way round); and
the deadman, which is the stream itself: no message for ``deadman_s`` means one zero command,
then silence, so the safety layer's command timeout governs what follows, as for a gamepad.
Must never: talk to the robot or bypass the safety layer (its output is a request for
``SafetyLayer.filter``, which applies the host command timeout, speed limits and the bumper and
e-stop latches), read a clock (the loop passes ``now_s``; messages are stamped on the loop's
clock when it first sees them), or block: messages arrive on the server's thread and only a
lock held for a few assignments is shared.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Protocol

from firmware_proto.state import ScoutState
from firmware_proto.units import twist_to_wheels
from scoutd.runtime.loop import SourceOutput
from scoutd.runtime.safety import WheelCommand
from scoutd.runtime.teleop import TeleopMapping

log = logging.getLogger("scoutd.live.teleop")

#: Schema names the Teleop panel uses for its velocity messages (ROS 1, ROS 2 spelling).
TWIST_SCHEMAS = frozenset({"geometry_msgs/Twist", "geometry_msgs/msg/Twist"})
#: The panel's default topic; any topic is accepted as long as the schema is a Twist.
DEFAULT_TELEOP_TOPIC = "/cmd_vel"
DEFAULT_DEADMAN_S = 0.5


@dataclass(frozen=True)
class Twist:
    """One velocity request from the browser: forward m/s, counter-clockwise rad/s."""

    linear_m_s: float
    angular_rad_s: float


class SeatKeeper(Protocol):
    """The driver's seat shared with other kinds of driver (the daemon's control socket)."""

    def take_seat_for(self, holder: str) -> str | None:
        """None when ``holder`` now has the seat, else who holds it."""

    def leave_seat_for(self, holder: str) -> None: ...


def viewer_name(client_id: int) -> str:
    """How a viewer holding the seat is named to other drivers."""
    return f"Foxglove viewer (client {client_id})"


class TwistFormatError(ValueError):
    """A teleop message that is not a usable Twist; the message says what was wrong."""


def parse_twist(data: bytes) -> Twist:
    """A JSON Twist (``{"linear": {"x": ..}, "angular": {"z": ..}}``). Raises TwistFormatError."""
    try:
        value = json.loads(data)
    except (UnicodeDecodeError, ValueError) as exc:
        raise TwistFormatError(f"not JSON ({exc})") from None
    except RecursionError:
        raise TwistFormatError("JSON nested too deeply for a Twist") from None
    if not isinstance(value, Mapping):
        raise TwistFormatError("not a JSON object with linear and angular")
    numbers = []
    for part, axis in (("linear", "x"), ("angular", "z")):
        vector = value.get(part, {})
        number = vector.get(axis, 0.0) if isinstance(vector, Mapping) else None
        if isinstance(number, bool) or not isinstance(number, (int, float)) or not math.isfinite(number):
            raise TwistFormatError(f"{part}.{axis} must be a finite number, got {number!r}")
        numbers.append(float(number))
    return Twist(numbers[0], numbers[1])


class BrowserTeleop:
    """A command source fed by ``offer`` from the live view's server thread.

    ``allowed`` False refuses every message (teleop is off unless configured). ``on_refused(
    client_id, reason)`` is told about each refused message (the live view logs it to the
    viewer); the same reason is logged once per client and cause, not per message.
    Velocities are clamped to ``mapping``'s full-stick figures, the same as a gamepad's.
    ``seat_keeper``: the seat is taken from (and left to) it, shared with its other drivers.
    """

    def __init__(
        self,
        *,
        allowed: bool,
        mapping: TeleopMapping | None = None,
        deadman_s: float = DEFAULT_DEADMAN_S,
        on_refused: Callable[[int, str], None] | None = None,
        seat_keeper: SeatKeeper | None = None,
    ) -> None:
        if not (isinstance(deadman_s, (int, float)) and math.isfinite(deadman_s) and deadman_s > 0):
            raise ValueError(f"deadman_s must be a number of seconds above 0, got {deadman_s!r}")
        self.allowed = bool(allowed)
        self.mapping = mapping or TeleopMapping()
        self.deadman_s = float(deadman_s)
        self._on_refused = on_refused
        self.seat_keeper = seat_keeper
        self._lock = threading.Lock()
        self._seat: int | None = None
        self._latest: Twist | None = None
        self._received = 0
        self._seen = 0
        self._fresh_s: float | None = None
        self._driving = False
        self._logged: set[tuple[int, str]] = set()
        self.refused = 0

    # -- the server's side -------------------------------------------------------------------
    @property
    def seat(self) -> int | None:
        """The id of the client holding the seat, or None."""
        return self._seat

    def offer(self, client_id: int, schema_name: str, encoding: str, data: bytes) -> bool:
        """A message a client published; True when it was taken as the latest command."""
        if not self.allowed:
            return self._refuse(client_id, "teleop is off on this robot ([live] allow_teleop = false)")
        if schema_name not in TWIST_SCHEMAS or encoding != "json":
            return self._refuse(
                client_id,
                f"expected a JSON Twist ({', '.join(sorted(TWIST_SCHEMAS))}), got {schema_name!r} in {encoding!r}",
            )
        try:
            twist = parse_twist(data)
        except TwistFormatError as exc:
            return self._refuse(client_id, f"bad Twist: {exc}")
        with self._lock:
            if self._seat is None:
                # lock order: this lock, then the keeper's; the keeper never calls back in here
                elsewhere = self.seat_keeper.take_seat_for(viewer_name(client_id)) if self.seat_keeper else None
                if elsewhere is not None:
                    holder_text = elsewhere
                else:
                    self._seat = client_id
            if self._seat is not None:
                holder_text = f"another viewer (client {self._seat})"
            if self._seat == client_id:
                self._latest = twist
                self._received += 1
                return True
        return self._refuse(client_id, f"{holder_text} holds the driver's seat")

    def release(self, client_id: int) -> None:
        """The client left or stopped publishing: free the seat if it held it (the deadman stops
        the robot within ``deadman_s``)."""
        with self._lock:
            held = self._seat == client_id
            if held:
                self._seat = None
                self._latest = None
        if held and self.seat_keeper is not None:
            self.seat_keeper.leave_seat_for(viewer_name(client_id))
        self._logged = {entry for entry in self._logged if entry[0] != client_id}

    def _refuse(self, client_id: int, reason: str) -> bool:
        self.refused += 1
        if (client_id, reason) not in self._logged:
            self._logged.add((client_id, reason))
            log.warning("event=teleop_refused client=%s reason=%r", client_id, reason)
        if self._on_refused is not None:
            self._on_refused(client_id, reason)
        return False

    # -- the loop's side ---------------------------------------------------------------------
    def poll(self, now_s: float, state: ScoutState | None) -> SourceOutput:
        with self._lock:
            twist, received = self._latest, self._received
        if received != self._seen and twist is not None:
            self._seen = received
            self._fresh_s = now_s
        fresh = twist is not None and self._fresh_s is not None and now_s - self._fresh_s < self.deadman_s
        if not fresh:
            if self._driving:
                self._driving = False
                return SourceOutput(WheelCommand(0, 0, "human"), self._record(None))
            return SourceOutput(None, self._record(None))
        assert twist is not None
        self._driving = True
        right, left = twist_to_wheels(
            max(-self.mapping.max_linear_m_s, min(self.mapping.max_linear_m_s, twist.linear_m_s)),
            max(-self.mapping.max_angular_rad_s, min(self.mapping.max_angular_rad_s, twist.angular_rad_s)),
        )
        return SourceOutput(WheelCommand(int(right), int(left), "human"), self._record(twist))

    def _record(self, twist: Twist | None) -> dict:
        """The input as a recording stores it in the step's joystick field."""
        return {
            "input": "foxglove",
            "seat": self._seat,
            "deadman": twist is not None,
            "linear_m_s": twist.linear_m_s if twist else 0.0,
            "angular_rad_s": twist.angular_rad_s if twist else 0.0,
        }
