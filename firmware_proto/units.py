"""Firmware units, SI units and the Scout's wheel mapping.

Owns: the conversion constants of the Scout protocol (§10, §14 of the protocol reference) and
the translation/steer <-> wheel-speed mapping. Must never: do I/O, keep state, or round in a
way the Nomadic client would not (the forward mapping truncates toward zero, as C does).

Firmware units: positions 0.1 in, headings 0.1 degree, wheel speeds 0.1 in/s, accelerations
0.1 in/s^2, sonar ranges whole inches, controller time milliseconds.
"""

from __future__ import annotations

import math

METRES_PER_INCH = 0.0254
METRES_PER_TENTH_INCH = 0.00254
RADIANS_PER_TENTH_DEGREE = math.pi / 1800.0

#: Nomadic's ROTATION_CONSTANT: inches of wheel travel per degree of body rotation.
ROTATION_CONSTANT_IN_PER_DEG = 0.118597
#: Wheel separation implied by ROTATION_CONSTANT (§14): about 13.59 in.
WHEEL_SEPARATION_IN = 2.0 * ROTATION_CONSTANT_IN_PER_DEG * 180.0 / math.pi
WHEEL_SEPARATION_M = WHEEL_SEPARATION_IN * METRES_PER_INCH

#: Largest magnitude a sign-magnitude 16-bit field can carry (a wheel speed, 0.1 in/s, among them).
S16_MAX = 32767
#: Largest sonar range a reading carries: one byte of whole inches, 255 meaning no echo (§5).
SONAR_MAX_IN = 255
#: Emulator default wheel-speed limit (§14), 0.1 in/s (about 1 m/s).
DEFAULT_MAX_WHEEL_SPEED = 393
#: Emulator default acceleration until AC sets another (§14), 0.1 in/s^2.
DEFAULT_ACCELERATION = 300

#: Voltage ranges of the two supplies (§3).
RANGE_CPU_VOLTAGE = 12.0
RANGE_MOTOR_VOLTAGE = 12.85


def tenth_inches_to_m(value: float) -> float:
    return value * METRES_PER_TENTH_INCH


def m_to_tenth_inches(value_m: float) -> float:
    return value_m / METRES_PER_TENTH_INCH


def inches_to_m(value_in: float) -> float:
    return value_in * METRES_PER_INCH


def m_to_inches(value_m: float) -> float:
    return value_m / METRES_PER_INCH


def tenth_degrees_to_rad(value: float) -> float:
    return value * RADIANS_PER_TENTH_DEGREE


def rad_to_tenth_degrees(value_rad: float) -> float:
    return value_rad / RADIANS_PER_TENTH_DEGREE


def heading_to_wire(heading_rad: float) -> int:
    """Heading in radians (CCW positive) to the reported 0..3599 tenths of a degree."""
    return int(math.floor(rad_to_tenth_degrees(heading_rad))) % 3600


def voltage_from_raw(raw: int, supply_range_v: float) -> float:
    """Raw voltage byte to volts: V = (2 + raw * 3 / 255) * R / 5 (§3)."""
    return (2.0 + raw * 3.0 / 255.0) * supply_range_v / 5.0


def voltage_to_raw(volts: float, supply_range_v: float) -> int:
    """Inverse of :func:`voltage_from_raw`, rounded and clamped to a byte."""
    raw = round((volts * 5.0 / supply_range_v - 2.0) * 255.0 / 3.0)
    return max(0, min(255, raw))


def scout_vm(trans: float, steer: float) -> tuple[int, int]:
    """Nomadic ``scout_vm``: translation (0.1 in/s) and steer (0.1 deg/s) to wheel speeds.

    Returns ``(right, left)`` in 0.1 in/s; the steer term is truncated toward zero once and
    applied with opposite signs, exactly as the C macro does (scout_vm(100, 300) -> (135, 65)).
    """
    delta = int(steer * ROTATION_CONSTANT_IN_PER_DEG)
    return int(trans) + delta, int(trans) - delta


def wheels_to_trans_steer(right: float, left: float) -> tuple[float, float]:
    """Inverse of :func:`scout_vm` without truncation: (0.1 in/s, 0.1 deg/s)."""
    return (right + left) / 2.0, (right - left) / (2.0 * ROTATION_CONSTANT_IN_PER_DEG)


def twist_to_wheels(linear_m_s: float, angular_rad_s: float) -> tuple[float, float]:
    """Body velocity (m/s, rad/s CCW) to wheel speeds (right, left) in 0.1 in/s, unrounded."""
    half = angular_rad_s * WHEEL_SEPARATION_M / 2.0
    return m_to_tenth_inches(linear_m_s + half), m_to_tenth_inches(linear_m_s - half)


def wheels_to_twist(right: float, left: float) -> tuple[float, float]:
    """Wheel speeds (right, left) in 0.1 in/s to body velocity (m/s, rad/s CCW)."""
    right_m_s = tenth_inches_to_m(right)
    left_m_s = tenth_inches_to_m(left)
    return (right_m_s + left_m_s) / 2.0, (right_m_s - left_m_s) / WHEEL_SEPARATION_M
