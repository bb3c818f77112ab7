"""The split between sensing and drive, and the base that joins them back into one robot.

Owns: the two small shapes a robot backend offers (``Sensing``: the Scout state from the
serial controller, i.e. sonar, bumpers, e-stop, battery; ``Drive``: wheel commands and wheel
odometry), the ``WheelOdometry`` snapshot a drive reports, and ``MergedBase``, which makes a
serial ``ScoutDriver`` (sensing) plus a CAN drive (wheels) answer the same calls the control
loop makes of a ``ScoutDriver``. Must never: speak bytes or frames (the drivers do), decide
motion, or import ``sim_backend`` / ``scoutd``.

On a retrofitted Scout the serial controller's own wheel fields describe motors that are no
longer fitted, so ``MergedBase`` replaces x, y, heading, both wheel speeds and the two
"wheel moving" status bits with the CAN drive's odometry; every other field (sonar, bumpers,
e-stop, battery, controller time) is the serial controller's.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

from firmware_proto import units
from firmware_proto.messages import STANDARD_SONAR_ORDER
from firmware_proto.state import ScoutState

#: A measured wheel speed below this (0.1 in/s) counts as standing still for the status bits.
_MOVING_TENTH_IN_S = 0.5
_LEFT_MOVING, _RIGHT_MOVING = 0x01, 0x02


@dataclass(frozen=True)
class WheelOdometry:
    """Where the wheels say the robot is: SI units, heading counter-clockwise, from the pose at
    the last zeroing. ``samples`` counts the encoder updates integrated so far."""

    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0
    right_wheel_m_s: float = 0.0
    left_wheel_m_s: float = 0.0
    samples: int = 0


@runtime_checkable
class Sensing(Protocol):
    """The robot's senses: sonar, bumpers, e-stop, battery (the serial Scout controller)."""

    def read_state(self) -> ScoutState: ...


@runtime_checkable
class Drive(Protocol):
    """The robot's wheels. Speeds in 0.1 in/s (right, left), as the serial VM command takes."""

    def drive_wheels(self, right_wheel_speed: int, left_wheel_speed: int) -> object: ...

    def stop(self) -> object: ...

    def close(self) -> None: ...

    @property
    def is_connected(self) -> bool: ...


@runtime_checkable
class OdometryDrive(Drive, Protocol):
    """A drive that integrates its own wheel odometry and can be restarted after a fault."""

    def odometry(self) -> WheelOdometry: ...

    def zero_odometry(self) -> WheelOdometry: ...

    def reconnect(self, policy: object | None = None) -> None: ...


def _s16(value: float) -> int:
    rounded = int(round(value))
    return max(-units.S16_MAX, min(units.S16_MAX, rounded))


def merge_state(sensed: ScoutState, odometry: WheelOdometry) -> ScoutState:
    """``sensed`` with its pose, wheel speeds and wheel-moving bits taken from ``odometry``.

    Positions saturate at the s16 range as the serial controller reports them (about ±83 m).
    """
    right = units.m_to_tenth_inches(odometry.right_wheel_m_s)
    left = units.m_to_tenth_inches(odometry.left_wheel_m_s)
    status = sensed.motor_status & ~(_LEFT_MOVING | _RIGHT_MOVING)
    status |= _LEFT_MOVING if abs(left) >= _MOVING_TENTH_IN_S else 0
    status |= _RIGHT_MOVING if abs(right) >= _MOVING_TENTH_IN_S else 0
    heading = odometry.heading_rad if math.isfinite(odometry.heading_rad) else 0.0
    return replace(
        sensed,
        x_tenth_in=_s16(units.m_to_tenth_inches(odometry.x_m)),
        y_tenth_in=_s16(units.m_to_tenth_inches(odometry.y_m)),
        heading_tenth_deg=units.heading_to_wire(heading),
        right_wheel_speed=_s16(right),
        left_wheel_speed=_s16(left),
        motor_status=status,
    )


class MergedBase:
    """A serial Scout controller for the senses and a CAN drive for the wheels, behind the
    calls ``scoutd.runtime.loop.ControlLoop`` makes of a ``ScoutDriver``.

    ``sensing`` is a ``drivers.scout.ScoutDriver`` (or anything with its ``read_state``,
    ``set_watchdog``, ``configure_sonar``, ``reconnect``, ``close``, ``is_connected``);
    ``drive`` an ``OdometryDrive`` such as ``drivers.odrive_can.OdriveCanDrive``. Every call
    raises what the part it reaches raises: a CAN fault is a ``LinkError`` like a lost serial
    link, a drive not yet in closed loop a ``RejectedError``.
    """

    def __init__(self, sensing, drive: OdometryDrive) -> None:
        self.sensing = sensing
        self.drive = drive
        self._last_state: ScoutState | None = None

    def _merged(self, sensed: ScoutState) -> ScoutState:
        state = merge_state(sensed, self.drive.odometry())
        self._last_state = state
        return state

    # -- the calls the control loop makes --------------------------------------------------------
    def set_watchdog(self, timeout_s: int) -> ScoutState:
        """CONF_TM on the serial controller (its watchdog guards only its own outputs)."""
        return self._merged(self.sensing.set_watchdog(timeout_s))

    def configure_sonar(self, rate_4ms: int = 15, order: Sequence[int] = STANDARD_SONAR_ORDER) -> ScoutState:
        return self._merged(self.sensing.configure_sonar(rate_4ms, order))

    def zero_odometry(self) -> ScoutState:
        """Zero the CAN odometry (the pose the merged state reports); the serial controller's
        own odometry is not consulted, so no slow ZR is sent."""
        self.drive.zero_odometry()
        return self._merged(self.sensing.read_state())

    def drive_wheels(self, right_wheel_speed: int, left_wheel_speed: int) -> ScoutState:
        """Command the CAN wheels (0.1 in/s), then read the senses (GS): one merged state."""
        self.drive.drive_wheels(right_wheel_speed, left_wheel_speed)
        return self._merged(self.sensing.read_state())

    def read_state(self) -> ScoutState:
        return self._merged(self.sensing.read_state())

    def stop(self) -> ScoutState:
        """Zero the CAN wheels and disarm them, then read the senses."""
        self.drive.stop()
        return self._merged(self.sensing.read_state())

    def reconnect(self, policy=None) -> None:
        """Bring back whichever part is down: the serial link (with ``policy``), the CAN drive
        (clear its fault, start it again). Re-sends no motion."""
        if not self.sensing.is_connected:
            self.sensing.reconnect(policy)
        if not self.drive.is_connected:
            self.drive.reconnect(policy)

    @property
    def is_connected(self) -> bool:
        return self.sensing.is_connected and self.drive.is_connected

    @property
    def link(self):
        """The serial transport (the CAN bus belongs to the drive)."""
        return self.sensing.link

    @property
    def counters(self):
        return self.sensing.counters

    @property
    def last_state(self) -> ScoutState | None:
        return self._last_state

    def close(self) -> None:
        """Stop and close the drive, then the serial link; both are attempted."""
        try:
            self.drive.close()
        finally:
            self.sensing.close()

    def __enter__(self) -> "MergedBase":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
