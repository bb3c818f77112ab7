"""The simulated Scout's body: differential-drive motion, wall contact, odometry and battery.

Owns: the true pose and how wheel speeds move it (exact unicycle arcs), stopping the body
circle at a wall instead of letting it pass through, the six bumper zones in contact, the
odometry the controller believes (with optional wheel slip), and the battery voltages.
Must never: parse or build protocol bytes, ramp or limit wheel speeds (that is the firmware
emulation's job), read a clock, or start a thread. Everything is in SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_proto.units import WHEEL_SEPARATION_M
from sim_backend.world import Pose, World, wrap_angle

DEFAULT_BODY_RADIUS_M = 0.2
BUMPER_ZONE_COUNT = 6
BUMPER_ZONE_WIDTH_RAD = 2.0 * math.pi / BUMPER_ZONE_COUNT
#: A wall this close to the body's edge still presses the bumper. It must exceed the gap the
#: contact search leaves, so a robot stopped against a wall keeps reporting the contact.
CONTACT_TOLERANCE_M = 0.002
#: The body's centre moves at most this fraction of its radius between collision checks,
#: so even a coarse step cannot jump through a thin wall.
_SUBSTEP_FRACTION_OF_RADIUS = 0.25
#: The contact search stops once the centre's remaining uncertainty is this small.
_CONTACT_RESOLUTION_M = 1e-5
_NEEDS_RNG = "wheel slip needs a seeded numpy Generator: pass rng=np.random.default_rng(seed)"


def _check_step_args(dt_s: float, right_m_s: float, left_m_s: float) -> None:
    if not (math.isfinite(dt_s) and dt_s > 0.0):
        raise ValueError(f"dt_s must be a positive finite number of seconds, got {dt_s}")
    if not (math.isfinite(right_m_s) and math.isfinite(left_m_s)):
        raise ValueError(f"wheel speeds must be finite, got right={right_m_s}, left={left_m_s}")


def unicycle_pose(pose: Pose, right_m_s: float, left_m_s: float, wheel_separation_m: float, dt_s: float) -> Pose:
    """Pose after ``dt_s`` at constant wheel speeds: a straight line or an exact circular arc."""
    linear = (right_m_s + left_m_s) / 2.0
    angular = (right_m_s - left_m_s) / wheel_separation_m
    turned = angular * dt_s
    if abs(turned) < 1e-9:
        # The arc formula divides by the turn rate; at these rates the chord is exact enough.
        mid = pose.heading + turned / 2.0
        return Pose(
            pose.x + linear * dt_s * math.cos(mid),
            pose.y + linear * dt_s * math.sin(mid),
            wrap_angle(pose.heading + turned),
        )
    radius = linear / angular
    heading = pose.heading + turned
    return Pose(
        pose.x + radius * (math.sin(heading) - math.sin(pose.heading)),
        pose.y - radius * (math.cos(heading) - math.cos(pose.heading)),
        wrap_angle(heading),
    )


def bumper_bits(world: World, pose: Pose, body_radius_m: float) -> int:
    """Bit i set for each bumper zone i touching a wall (zone 0 ahead, counter-clockwise)."""
    if world.walls.shape[0] == 0:
        return 0
    points, distances = world.nearest_wall_points(pose.x, pose.y)
    bits = 0
    for px, py in points[distances <= body_radius_m + CONTACT_TOLERANCE_M]:
        bearing = math.atan2(py - pose.y, px - pose.x) - pose.heading
        # Zone 0 is centred ahead, so shift by half a zone before dividing.
        zone = int(((bearing + BUMPER_ZONE_WIDTH_RAD / 2.0) % (2.0 * math.pi)) // BUMPER_ZONE_WIDTH_RAD)
        bits |= 1 << (zone % BUMPER_ZONE_COUNT)
    return bits


@dataclass(frozen=True)
class StepResult:
    """What one body step did: the new true pose, the wheel speeds actually achieved (0 when a
    wall stopped the motion), whether a wall blocked it, and the bumper zones now pressed."""

    pose: Pose
    right_m_s: float
    left_m_s: float
    blocked: bool
    bumper_bits: int


class DiffDriveBody:
    """A circular differential-drive robot that stops at walls instead of passing through."""

    def __init__(
        self,
        pose: Pose = Pose(0.0, 0.0, 0.0),
        *,
        body_radius_m: float = DEFAULT_BODY_RADIUS_M,
        wheel_separation_m: float = WHEEL_SEPARATION_M,
    ) -> None:
        if not body_radius_m > 0.0:
            raise ValueError(f"body_radius_m must be positive, got {body_radius_m}")
        if not wheel_separation_m > 0.0:
            raise ValueError(f"wheel_separation_m must be positive, got {wheel_separation_m}")
        self.body_radius_m = float(body_radius_m)
        self.wheel_separation_m = float(wheel_separation_m)
        self.pose = Pose(float(pose.x), float(pose.y), wrap_angle(float(pose.heading)))

    def place(self, pose: Pose) -> None:
        """Put the body at ``pose`` (a person lifting the robot), without collision checks."""
        self.pose = Pose(float(pose.x), float(pose.y), wrap_angle(float(pose.heading)))

    def step(self, dt_s: float, right_m_s: float, left_m_s: float, world: World) -> StepResult:
        """Move for ``dt_s`` at the given wheel speeds, stopping at the first wall contact.

        Raises:
            ValueError: ``dt_s`` is not positive or a speed is not finite.
        """
        _check_step_args(dt_s, right_m_s, left_m_s)
        start = self.pose
        radius = self.body_radius_m

        def clearance(pose: Pose) -> float:
            return float(world.distances_to_walls(pose.x, pose.y).min()) if world.walls.shape[0] else math.inf

        def pose_at(fraction: float) -> Pose:
            return unicycle_pose(start, right_m_s, left_m_s, self.wheel_separation_m, dt_s * fraction)

        # A body already overlapping a wall (placed there) may move out but not deeper.
        allowed = min(radius, clearance(start))
        travel = max(abs(right_m_s), abs(left_m_s)) * dt_s
        substeps = max(1, math.ceil(travel / (radius * _SUBSTEP_FRACTION_OF_RADIUS)))
        free_until = 0.0
        blocked = False
        for index in range(1, substeps + 1):
            fraction = index / substeps
            if clearance(pose_at(fraction)) >= allowed:
                free_until = fraction
                continue
            blocked = True
            lo, hi = free_until, fraction
            while (hi - lo) * travel > _CONTACT_RESOLUTION_M:
                mid = (lo + hi) / 2.0
                if clearance(pose_at(mid)) >= allowed:
                    lo = mid
                else:
                    hi = mid
            free_until = lo
            break
        self.pose = pose_at(free_until) if free_until > 0.0 else start
        achieved_right, achieved_left = (0.0, 0.0) if blocked else (float(right_m_s), float(left_m_s))
        return StepResult(self.pose, achieved_right, achieved_left, blocked, bumper_bits(world, self.pose, radius))


class Odometry:
    """The pose the controller believes, from the wheel travel its encoders report.

    With ``slip_sigma`` > 0 each wheel's speed is scaled by (1 + N(0, slip_sigma)) every step,
    so the belief drifts from the true pose the way slipping wheels make it drift. The pose can
    be overwritten, as the firmware's DP (position), DA (heading) and ZR (zero) commands do.
    """

    def __init__(
        self,
        pose: Pose = Pose(0.0, 0.0, 0.0),
        *,
        wheel_separation_m: float = WHEEL_SEPARATION_M,
        slip_sigma: float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if not (math.isfinite(slip_sigma) and slip_sigma >= 0.0):
            raise ValueError(f"slip_sigma must be a finite number >= 0, got {slip_sigma}")
        if slip_sigma > 0.0 and rng is None:
            raise ValueError(_NEEDS_RNG)
        self.wheel_separation_m = float(wheel_separation_m)
        self.slip_sigma = float(slip_sigma)
        self._rng = rng
        self.pose = Pose(float(pose.x), float(pose.y), wrap_angle(float(pose.heading)))
        self.wheel_speeds_m_s: tuple[float, float] = (0.0, 0.0)

    def integrate(self, dt_s: float, right_m_s: float, left_m_s: float) -> Pose:
        """Add ``dt_s`` of travel at the wheel speeds the wheels achieved; returns the belief."""
        _check_step_args(dt_s, right_m_s, left_m_s)
        if self.slip_sigma > 0.0:
            if self._rng is None:
                raise ValueError(_NEEDS_RNG)
            slip_right, slip_left = self._rng.normal(0.0, self.slip_sigma, size=2)
            right_m_s *= 1.0 + slip_right
            left_m_s *= 1.0 + slip_left
        self.wheel_speeds_m_s = (float(right_m_s), float(left_m_s))
        self.pose = unicycle_pose(self.pose, right_m_s, left_m_s, self.wheel_separation_m, dt_s)
        return self.pose

    def set_position(self, x_m: float, y_m: float) -> None:
        self.pose = Pose(float(x_m), float(y_m), self.pose.heading)

    def set_heading(self, heading_rad: float) -> None:
        self.pose = Pose(self.pose.x, self.pose.y, wrap_angle(float(heading_rad)))

    def zero(self) -> None:
        self.pose = Pose(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class BatteryParams:
    """Two lead-acid packs, one for the computer and one for the motors, in volts and hours.

    The CPU pack's full voltage stays below the 12.0 V top of its reported range so the
    firmware can encode it.
    """

    cpu_full_v: float = 11.9
    cpu_empty_v: float = 10.5
    motor_full_v: float = 12.7
    motor_empty_v: float = 10.5
    idle_drain_v_per_h: float = 0.15
    #: Extra motor-pack drain per m/s of mean absolute wheel speed.
    motion_drain_v_per_h_per_m_s: float = 0.6
    charge_v_per_h: float = 1.0
    initial_charge: float = 1.0

    def __post_init__(self) -> None:
        for name in ("idle_drain_v_per_h", "motion_drain_v_per_h_per_m_s", "charge_v_per_h"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"battery {name} must be >= 0, got {getattr(self, name)}")
        if not (self.cpu_empty_v < self.cpu_full_v and self.motor_empty_v < self.motor_full_v):
            raise ValueError("battery empty voltages must lie below the full voltages")
        if not 0.0 <= self.initial_charge <= 1.0:
            raise ValueError(f"battery initial_charge must lie in [0, 1], got {self.initial_charge}")


class Battery:
    """Voltages that sag slowly with time and faster while the wheels turn; charge when plugged in."""

    def __init__(self, params: BatteryParams = BatteryParams(), *, plugged_in: bool = False) -> None:
        self.params = params
        self.plugged_in = bool(plugged_in)
        self.cpu_voltage_v = params.cpu_empty_v + params.initial_charge * (params.cpu_full_v - params.cpu_empty_v)
        self.motor_voltage_v = params.motor_empty_v + params.initial_charge * (
            params.motor_full_v - params.motor_empty_v
        )

    @property
    def charging(self) -> bool:
        p = self.params
        return self.plugged_in and (self.cpu_voltage_v < p.cpu_full_v or self.motor_voltage_v < p.motor_full_v)

    @property
    def charge_fraction(self) -> float:
        """Motor pack state of charge in [0, 1]; the firmware maps it to low/medium/high."""
        p = self.params
        return (self.motor_voltage_v - p.motor_empty_v) / (p.motor_full_v - p.motor_empty_v)

    def plug_in(self) -> None:
        self.plugged_in = True

    def unplug(self) -> None:
        self.plugged_in = False

    def step(self, dt_s: float, right_m_s: float, left_m_s: float) -> None:
        _check_step_args(dt_s, right_m_s, left_m_s)
        p = self.params
        hours = dt_s / 3600.0
        charge = p.charge_v_per_h if self.plugged_in else 0.0
        motion = p.motion_drain_v_per_h_per_m_s * (abs(right_m_s) + abs(left_m_s)) / 2.0
        self.cpu_voltage_v = _clamp(
            self.cpu_voltage_v + (charge - p.idle_drain_v_per_h) * hours, p.cpu_empty_v, p.cpu_full_v
        )
        self.motor_voltage_v = _clamp(
            self.motor_voltage_v + (charge - p.idle_drain_v_per_h - motion) * hours, p.motor_empty_v, p.motor_full_v
        )


def _clamp(value: float, low: float, high: float) -> float:
    return min(high, max(low, value))
