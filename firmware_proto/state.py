"""The Scout state package: the fixed 42-byte payload of every state reply (§7.3).

Owns: ``ScoutState`` (immutable, raw firmware units, lossless both ways) and ``MotorStatus``
(the Scout layout of the motor status byte, §14). Must never: do I/O or interpret the state
(what a bumper press means for motion is the runtime's business).
"""

from __future__ import annotations

import struct
from dataclasses import asdict, dataclass
from enum import IntEnum
from typing import Any

from firmware_proto import codecs, units
from firmware_proto.errors import DecodeError, EncodeError

SONAR_COUNT = 16
STATE_PAYLOAD_SIZE = 42
#: The state package's layout (§5): 16 sonar bytes, bumper (u8 + u16 = 24 bits, little-endian),
#: eight s16 fields read as u16, motor status, controller time u32, two voltage bytes.
_STATE_LAYOUT = struct.Struct("<16BBH8HBIBB")
BUMPER_ZONES = 6


class BatteryLevel(IntEnum):
    LOW = 0
    MEDIUM = 1
    HIGH = 2
    UNKNOWN = 3  # bit pattern 11 is not assigned by any source


@dataclass(frozen=True, slots=True)
class MotorStatus:
    """Motor status byte, Scout layout: bit0 left moving, bit1 right moving, bits2-3 battery,
    bit4 plugged in, bit5 charging, bit6 emergency stop pressed."""

    raw: int

    @classmethod
    def build(
        cls,
        *,
        left_moving: bool = False,
        right_moving: bool = False,
        battery: BatteryLevel = BatteryLevel.HIGH,
        plugged_in: bool = False,
        charging: bool = False,
        emergency_stop: bool = False,
    ) -> MotorStatus:
        return cls(
            int(left_moving)
            | int(right_moving) << 1
            | int(battery) << 2
            | int(plugged_in) << 4
            | int(charging) << 5
            | int(emergency_stop) << 6
        )

    @property
    def left_wheel_moving(self) -> bool:
        return bool(self.raw & 0x01)

    @property
    def right_wheel_moving(self) -> bool:
        return bool(self.raw & 0x02)

    @property
    def wheels_moving(self) -> bool:
        return bool(self.raw & 0x03)

    @property
    def battery_level(self) -> BatteryLevel:
        return BatteryLevel((self.raw >> 2) & 0x03)

    @property
    def plugged_in(self) -> bool:
        return bool(self.raw & 0x10)

    @property
    def charging(self) -> bool:
        return bool(self.raw & 0x20)

    @property
    def emergency_stop(self) -> bool:
        return bool(self.raw & 0x40)


@dataclass(frozen=True, slots=True)
class ScoutState:
    """One state package, in firmware units.

    Positions 0.1 in, headings 0.1 degree, wheel speeds 0.1 in/s, sonar inches (255 = no
    echo), controller time in milliseconds since power-on (u32, wrapping), voltages raw bytes.
    """

    sonar_ranges_in: tuple[int, ...] = (255,) * SONAR_COUNT
    bumper: int = 0
    x_tenth_in: int = 0
    y_tenth_in: int = 0
    heading_tenth_deg: int = 0
    turret_tenth_deg: int = 0
    right_wheel_speed: int = 0
    left_wheel_speed: int = 0
    turret_speed: int = 0
    compass: int = 0
    motor_status: int = 0
    controller_time_ms: int = 0
    cpu_voltage_raw: int = 0
    motor_voltage_raw: int = 0

    def __post_init__(self) -> None:
        if len(self.sonar_ranges_in) != SONAR_COUNT:
            raise EncodeError(f"sonar_ranges_in needs {SONAR_COUNT} readings, got {len(self.sonar_ranges_in)}")

    # -- wire ---------------------------------------------------------------------------
    @classmethod
    def decode(cls, payload: bytes) -> ScoutState:
        """Decode the 42-byte payload. Raises ``DecodeError`` for any other length."""
        if len(payload) != STATE_PAYLOAD_SIZE:
            raise DecodeError(f"Scout state payload must be {STATE_PAYLOAD_SIZE} bytes, got {len(payload)}")
        # One struct unpack for the whole package (the driver decodes one per exchange): the
        # sonar bytes, the 24-bit bumper as a byte and a u16, the eight sign-magnitude s16s as
        # u16s (turned into ints below, as codecs.decode_s16 does), then the status bytes.
        fields = _STATE_LAYOUT.unpack(payload)
        x, y, heading, turret, right, left, turret_speed, compass = (
            v if v < 0x8000 else -(v & 0x7FFF) for v in fields[18:26]
        )
        return cls(
            sonar_ranges_in=fields[:16],
            bumper=fields[16] | (fields[17] << 8),
            x_tenth_in=x,
            y_tenth_in=y,
            heading_tenth_deg=heading,
            turret_tenth_deg=turret,
            right_wheel_speed=right,
            left_wheel_speed=left,
            turret_speed=turret_speed,
            compass=compass,
            motor_status=fields[26],
            controller_time_ms=fields[27],
            cpu_voltage_raw=fields[28],
            motor_voltage_raw=fields[29],
        )

    def encode(self) -> bytes:
        """The 42-byte payload. Raises ``EncodeError`` if any field does not fit."""
        s16 = codecs.encode_s16
        return b"".join(
            (
                b"".join(codecs.encode_byte(r, f"sonar_{i}") for i, r in enumerate(self.sonar_ranges_in)),
                codecs.encode_bumper(self.bumper),
                s16(self.x_tenth_in, "x_tenth_in"),
                s16(self.y_tenth_in, "y_tenth_in"),
                s16(self.heading_tenth_deg, "heading_tenth_deg"),
                s16(self.turret_tenth_deg, "turret_tenth_deg"),
                s16(self.right_wheel_speed, "right_wheel_speed"),
                s16(self.left_wheel_speed, "left_wheel_speed"),
                s16(self.turret_speed, "turret_speed"),
                s16(self.compass, "compass"),
                codecs.encode_byte(self.motor_status, "motor_status"),
                codecs.encode_u32(self.controller_time_ms, "controller_time_ms"),
                codecs.encode_byte(self.cpu_voltage_raw, "cpu_voltage_raw"),
                codecs.encode_byte(self.motor_voltage_raw, "motor_voltage_raw"),
            )
        )

    # -- plain data (recording) ---------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["sonar_ranges_in"] = list(self.sonar_ranges_in)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScoutState:
        d = dict(d)
        d["sonar_ranges_in"] = tuple(d["sonar_ranges_in"])
        return cls(**d)

    # -- robot terms --------------------------------------------------------------------
    @property
    def status(self) -> MotorStatus:
        return MotorStatus(self.motor_status)

    @property
    def emergency_stop(self) -> bool:
        return self.status.emergency_stop

    @property
    def bumper_zones(self) -> tuple[int, ...]:
        """Pressed bumper zones (§14: six zones, zone 0 straight ahead, counter-clockwise)."""
        return tuple(i for i in range(BUMPER_ZONES) if self.bumper >> i & 1)

    @property
    def x_m(self) -> float:
        return units.tenth_inches_to_m(self.x_tenth_in)

    @property
    def y_m(self) -> float:
        return units.tenth_inches_to_m(self.y_tenth_in)

    @property
    def heading_rad(self) -> float:
        return units.tenth_degrees_to_rad(self.heading_tenth_deg)

    @property
    def cpu_voltage_v(self) -> float:
        return units.voltage_from_raw(self.cpu_voltage_raw, units.RANGE_CPU_VOLTAGE)

    @property
    def motor_voltage_v(self) -> float:
        return units.voltage_from_raw(self.motor_voltage_raw, units.RANGE_MOTOR_VOLTAGE)

    @property
    def sonar_ranges_m(self) -> tuple[float, ...]:
        return tuple(units.inches_to_m(r) for r in self.sonar_ranges_in)
