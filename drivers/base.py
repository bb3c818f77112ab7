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

Stops. The serial controller's CONF_TM watchdog does not reach the CAN motors, so every
stop that matters is made on the CAN side too: ``stop()`` and ``close()`` send zero velocity,
then idle; a lost serial link (any ``LinkError`` from the senses) does the same before the
error is raised, because the runtime cannot see the wheels once it is blind; a CAN fault is
stopped by the drive itself when it latches. A drive that was stopped is idle, so a zero
command needs nothing from it; the first non-zero command arms it again (start-up, and with
``ready_timeout_s`` a wait for closed loop).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol, TypeVar, runtime_checkable

from firmware_proto import units
from firmware_proto.errors import LinkError, RejectedError
from firmware_proto.messages import STANDARD_SONAR_ORDER, SonarReply
from firmware_proto.state import ScoutState

if TYPE_CHECKING:  # for annotations only: a CAN-only robot never loads the serial driver (pyserial)
    from drivers.link import SerialLink, Tap
    from drivers.scout import LinkCounters, ReconnectPolicy, ScoutDriver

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

    def start(self) -> None: ...

    def wait_ready(self, timeout_s: float = 1.0) -> None: ...

    @property
    def stopped(self) -> bool: ...

    @property
    def ready(self) -> bool: ...


_T = TypeVar("_T")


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
    ``drive`` an ``OdometryDrive`` such as ``drivers.odrive_can.OdriveCanDrive``.
    ``ready_timeout_s`` None leaves waiting for closed loop to the caller (``reconnect`` and
    re-arming return at once; driving before the axes are ready raises the drive's
    ``RejectedError``); a number makes both wait that long on the drive's clock. Every call
    raises what the part it reaches raises: a CAN fault is a ``LinkError`` like a lost serial
    link, a drive not yet in closed loop a ``RejectedError``. The parts stay reachable as
    ``sensing`` and ``wheel_drive``; ``drive(v, w)`` is the body-velocity call, as on a
    ``ScoutDriver``.
    """

    def __init__(self, sensing: ScoutDriver, drive: OdometryDrive, *, ready_timeout_s: float | None = None) -> None:
        if ready_timeout_s is not None and not (
            isinstance(ready_timeout_s, (int, float)) and math.isfinite(ready_timeout_s) and ready_timeout_s > 0
        ):
            raise ValueError(f"ready_timeout_s = {ready_timeout_s!r}: expected seconds > 0, or None")
        self.sensing = sensing
        self.wheel_drive = drive
        self.ready_timeout_s = ready_timeout_s
        self._last_state: ScoutState | None = None

    def _merged(self, sensed: ScoutState) -> ScoutState:
        state = merge_state(sensed, self.wheel_drive.odometry())
        self._last_state = state
        return state

    def _sense(self, call: Callable[[], _T]) -> _T:
        """One call to the serial controller; losing it stops the CAN wheels first."""
        try:
            return call()
        except LinkError:
            self._stop_wheels_best_effort()
            raise

    def _stop_wheels_best_effort(self) -> None:
        try:
            self.wheel_drive.stop()
        except LinkError:
            pass  # the CAN side is down too; its own fault latch already stopped what it could

    def _arm(self) -> None:
        """Start the stopped drive again. Axes that will not arm mid-run are a lost link to the
        runtime (stop latched, reconnect with back-off), not one refused command per tick."""
        self.wheel_drive.start()
        if self.ready_timeout_s is None:
            return
        try:
            self.wheel_drive.wait_ready(self.ready_timeout_s)
        except RejectedError as exc:
            raise LinkError(f"the wheels would not arm again: {exc}") from exc

    # -- the calls the control loop makes --------------------------------------------------------
    def set_watchdog(self, timeout_s: int) -> ScoutState:
        """CONF_TM on the serial controller (its watchdog guards only its own outputs; the CAN
        axes need their own, see ``drivers.odrive_can``)."""
        return self._merged(self._sense(lambda: self.sensing.set_watchdog(timeout_s)))

    def configure_sonar(self, rate_4ms: int = 15, order: Sequence[int] = STANDARD_SONAR_ORDER) -> ScoutState:
        return self._merged(self._sense(lambda: self.sensing.configure_sonar(rate_4ms, order)))

    def zero_odometry(self) -> ScoutState:
        """Zero the CAN odometry (the pose the merged state reports); the serial controller's
        own odometry is not consulted, so no slow ZR is sent."""
        self.wheel_drive.zero_odometry()
        return self._merged(self._sense(self.sensing.read_state))

    def drive_wheels(self, right_wheel_speed: int, left_wheel_speed: int) -> ScoutState:
        """Command the CAN wheels (0.1 in/s), then read the senses (GS): one merged state.

        Refused with the serial link's ``LinkError`` while that link is down (the wheels are
        stopped first). A stopped drive stays idle for a zero command and is armed again for
        any other."""
        if not self.sensing.is_connected:
            self._stop_wheels_best_effort()
            raise LinkError(
                "the serial link to the Scout controller is down, so the robot is blind; "
                "the CAN wheels were stopped; reconnect() first"
            )
        if self.wheel_drive.stopped:
            if right_wheel_speed == 0 and left_wheel_speed == 0:
                return self.read_state()
            self._arm()
        self.wheel_drive.drive_wheels(right_wheel_speed, left_wheel_speed)
        return self._merged(self._sense(self.sensing.read_state))

    def drive(self, linear_m_s: float, angular_rad_s: float) -> ScoutState:
        """A body velocity (m/s forward, rad/s counter-clockwise) as wheel speeds, truncated
        toward zero like ``ScoutDriver.drive``. Raises ``ValueError`` for a non-finite value."""
        for name, value in (("linear_m_s", linear_m_s), ("angular_rad_s", angular_rad_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}; nothing was sent")
        right, left = units.twist_to_wheels(linear_m_s, angular_rad_s)
        return self.drive_wheels(int(right), int(left))

    def read_state(self) -> ScoutState:
        return self._merged(self._sense(self.sensing.read_state))

    def read_sonar(self) -> SonarReply:
        """The serial controller's sonar reply (GET_SN); sonar is sensing, untouched by CAN."""
        return self._sense(self.sensing.read_sonar)

    def stop(self) -> ScoutState:
        """Zero the CAN wheels and idle them, then read the senses."""
        self.wheel_drive.stop()
        return self._merged(self._sense(self.sensing.read_state))

    def reconnect(self, policy: ReconnectPolicy | None = None) -> None:
        """Bring back whichever part is down: the serial link (with ``policy``), the CAN drive
        (clear its fault, start it again, and with ``ready_timeout_s`` wait for closed loop).
        Re-sends no motion. Raises what the failing part raises (``LinkError``, or the
        drive's ``RejectedError`` when the axes never report closed loop)."""
        if not self.sensing.is_connected:
            self.sensing.reconnect(policy)
        # A start-up an earlier attempt left unready is run again: its frames may have been lost.
        if not self.wheel_drive.is_connected or not (self.wheel_drive.stopped or self.wheel_drive.ready):
            self.wheel_drive.reconnect(policy)
            if self.ready_timeout_s is not None:
                self.wheel_drive.wait_ready(self.ready_timeout_s)

    @property
    def is_connected(self) -> bool:
        return self.sensing.is_connected and self.wheel_drive.is_connected

    @property
    def link(self) -> SerialLink | None:
        """The serial transport (the CAN bus belongs to the drive)."""
        return self.sensing.link

    @property
    def counters(self) -> LinkCounters:
        return self.sensing.counters

    @property
    def last_state(self) -> ScoutState | None:
        return self._last_state

    def add_tap(self, tap: Tap) -> None:
        """Tap the serial link (``tap(direction, data, t)``); the drive has its own ``add_tap``."""
        self.sensing.add_tap(tap)

    def remove_tap(self, tap: Tap) -> None:
        self.sensing.remove_tap(tap)

    def close(self) -> None:
        """Stop and close the drive, then the serial link; both are attempted."""
        try:
            self.wheel_drive.close()
        finally:
            self.sensing.close()

    def __enter__(self) -> MergedBase:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
