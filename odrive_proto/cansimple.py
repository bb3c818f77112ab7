"""The CANSimple codec: one frozen dataclass per message, a table from command id to class.

Owns: the 11-bit standard identifier (``node_id << 5 | command_id``), the little-endian
payload of each supported message with its length and range checks, remote (RTR) requests for
the messages a controller answers on request, and the named constants of axis states,
control and input modes and axis error bits. Must never: do I/O, import python-can, keep
state between calls, or read a clock; the drive client and the emulated controllers do that.

Frame-level choices where the message list is silent:

* Heartbeat is sent with DLC 8: the seven bytes of its four fields and one reserved zero byte
  (what ODrive firmware puts on the wire). Decoding accepts 7 or 8 bytes and ignores byte 7.
* Messages without fields (Estop, Clear_Errors) have DLC 0; decoding refuses extra bytes.
* A remote request carries no data; :attr:`RemoteRequest.dlc` is the length of the answer,
  which is what a classic CAN RTR frame's DLC announces and some adapters insist on.
* Float fields of commands must be finite on both encode and decode, so a controller never
  acts on NaN; telemetry floats (encoder estimates, bus voltage) may be NaN or infinite,
  because a controller reports what it measures.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag
from typing import ClassVar

from firmware_proto.errors import EncodeError, FrameError

NODE_ID_BITS = 6
COMMAND_ID_BITS = 5
MAX_NODE_ID = (1 << NODE_ID_BITS) - 1
MAX_COMMAND_ID = (1 << COMMAND_ID_BITS) - 1
MAX_STANDARD_ID = 0x7FF
_U8_MAX = 0xFF
_U32_MAX = 0xFFFF_FFFF
_F32_MAX = 3.4028234663852886e38


class CanFrameError(FrameError):
    """A CAN frame that is not a valid CANSimple message (identifier, length, values)."""


class AxisState(IntEnum):
    UNDEFINED = 0
    IDLE = 1
    STARTUP_SEQUENCE = 2
    FULL_CALIBRATION_SEQUENCE = 3
    MOTOR_CALIBRATION = 4
    ENCODER_INDEX_SEARCH = 6
    ENCODER_OFFSET_CALIBRATION = 7
    CLOSED_LOOP_CONTROL = 8


class ControlMode(IntEnum):
    VOLTAGE = 0
    TORQUE = 1
    VELOCITY = 2
    POSITION = 3


class InputMode(IntEnum):
    INACTIVE = 0
    PASSTHROUGH = 1
    VEL_RAMP = 2


class AxisError(IntFlag):
    """Axis error bits (ODrive firmware 0.5 numbering); 0 means healthy."""

    NONE = 0
    INVALID_STATE = 0x01
    DC_BUS_UNDER_VOLTAGE = 0x02
    DC_BUS_OVER_VOLTAGE = 0x04
    MOTOR_FAILED = 0x40
    ENCODER_FAILED = 0x100
    CONTROLLER_FAILED = 0x200
    WATCHDOG_TIMER_EXPIRED = 0x800
    ESTOP_REQUESTED = 0x4000


# -- field checks -------------------------------------------------------------------------------


def _check_uint(value: object, name: str, maximum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise EncodeError(f"{name} must be a whole number 0..{maximum}, got {value!r}")
    if not 0 <= value <= maximum:
        raise EncodeError(f"{name} = {value} does not fit 0..{maximum}")
    return value


def _check_f32(value: object, name: str, *, finite: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EncodeError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if finite and not math.isfinite(v):
        raise EncodeError(f"{name} must be finite, got {value!r}; nothing was sent")
    if math.isfinite(v) and abs(v) > _F32_MAX:
        raise EncodeError(f"{name} = {value!r} is beyond the float32 range (±{_F32_MAX:.4g})")
    return v


def _check_size(cls: type, data: bytes, sizes: tuple[int, ...]) -> None:
    if len(data) not in sizes:
        expected = " or ".join(str(s) for s in sizes)
        raise CanFrameError(f"{cls.__name__} needs {expected} data bytes, got {len(data)}", bytes(data))


def _finite_or_refuse(cls: type, data: bytes, **values: float) -> None:
    for name, value in values.items():
        if not math.isfinite(value):
            raise CanFrameError(f"{cls.__name__}.{name} is {value!r}; a command must carry finite numbers", bytes(data))


# -- messages ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Heartbeat:
    """Controller -> host, periodic: the axis's error bits and state."""

    COMMAND_ID: ClassVar[int] = 0x001
    SIZE: ClassVar[int] = 8
    axis_error: int
    axis_state: int
    procedure_result: int = 0
    trajectory_done: int = 1

    def encode(self) -> bytes:
        return struct.pack(
            "<IBBBx",
            _check_uint(self.axis_error, "axis_error", _U32_MAX),
            _check_uint(self.axis_state, "axis_state", _U8_MAX),
            _check_uint(self.procedure_result, "procedure_result", _U8_MAX),
            _check_uint(self.trajectory_done, "trajectory_done", _U8_MAX),
        )

    @classmethod
    def decode(cls, data: bytes) -> Heartbeat:
        _check_size(cls, data, (7, 8))
        return cls(*struct.unpack_from("<IBBB", data))


@dataclass(frozen=True, slots=True)
class Estop:
    """Host -> controller: stop now; the axis sets ESTOP_REQUESTED and goes idle."""

    COMMAND_ID: ClassVar[int] = 0x002
    SIZE: ClassVar[int] = 0

    def encode(self) -> bytes:
        return b""

    @classmethod
    def decode(cls, data: bytes) -> Estop:
        _check_size(cls, data, (0,))
        return cls()


@dataclass(frozen=True, slots=True)
class SetAxisState:
    """Host -> controller: request an axis state (1 idle, 8 closed-loop control)."""

    COMMAND_ID: ClassVar[int] = 0x007
    SIZE: ClassVar[int] = 4
    requested_state: int

    def encode(self) -> bytes:
        return struct.pack("<I", _check_uint(self.requested_state, "requested_state", _U32_MAX))

    @classmethod
    def decode(cls, data: bytes) -> SetAxisState:
        _check_size(cls, data, (cls.SIZE,))
        return cls(*struct.unpack("<I", data))


@dataclass(frozen=True, slots=True)
class EncoderEstimates:
    """Controller -> host, periodic or on request: motor position (turns) and speed (turns/s)."""

    COMMAND_ID: ClassVar[int] = 0x009
    SIZE: ClassVar[int] = 8
    pos_turns: float
    vel_turns_s: float

    def encode(self) -> bytes:
        return struct.pack(
            "<ff",
            _check_f32(self.pos_turns, "pos_turns", finite=False),
            _check_f32(self.vel_turns_s, "vel_turns_s", finite=False),
        )

    @classmethod
    def decode(cls, data: bytes) -> EncoderEstimates:
        _check_size(cls, data, (cls.SIZE,))
        return cls(*struct.unpack("<ff", data))


@dataclass(frozen=True, slots=True)
class SetControllerMode:
    """Host -> controller: control mode (2 velocity) and input mode (1 passthrough)."""

    COMMAND_ID: ClassVar[int] = 0x00B
    SIZE: ClassVar[int] = 8
    control_mode: int
    input_mode: int

    def encode(self) -> bytes:
        return struct.pack(
            "<II",
            _check_uint(self.control_mode, "control_mode", _U32_MAX),
            _check_uint(self.input_mode, "input_mode", _U32_MAX),
        )

    @classmethod
    def decode(cls, data: bytes) -> SetControllerMode:
        _check_size(cls, data, (cls.SIZE,))
        return cls(*struct.unpack("<II", data))


@dataclass(frozen=True, slots=True)
class SetInputVel:
    """Host -> controller: motor speed set-point (turns/s) and torque feed-forward (N m)."""

    COMMAND_ID: ClassVar[int] = 0x00D
    SIZE: ClassVar[int] = 8
    vel_turns_s: float
    torque_ff: float = 0.0

    def encode(self) -> bytes:
        return struct.pack(
            "<ff",
            _check_f32(self.vel_turns_s, "vel_turns_s", finite=True),
            _check_f32(self.torque_ff, "torque_ff", finite=True),
        )

    @classmethod
    def decode(cls, data: bytes) -> SetInputVel:
        _check_size(cls, data, (cls.SIZE,))
        vel, torque = struct.unpack("<ff", data)
        _finite_or_refuse(cls, data, vel_turns_s=vel, torque_ff=torque)
        return cls(vel, torque)


@dataclass(frozen=True, slots=True)
class BusVoltageCurrent:
    """Controller -> host, on request: DC bus voltage (V) and current (A)."""

    COMMAND_ID: ClassVar[int] = 0x017
    SIZE: ClassVar[int] = 8
    bus_voltage_v: float
    bus_current_a: float

    def encode(self) -> bytes:
        return struct.pack(
            "<ff",
            _check_f32(self.bus_voltage_v, "bus_voltage_v", finite=False),
            _check_f32(self.bus_current_a, "bus_current_a", finite=False),
        )

    @classmethod
    def decode(cls, data: bytes) -> BusVoltageCurrent:
        _check_size(cls, data, (cls.SIZE,))
        return cls(*struct.unpack("<ff", data))


@dataclass(frozen=True, slots=True)
class ClearErrors:
    """Host -> controller: clear the axis error bits (the axis stays in its state)."""

    COMMAND_ID: ClassVar[int] = 0x018
    SIZE: ClassVar[int] = 0

    def encode(self) -> bytes:
        return b""

    @classmethod
    def decode(cls, data: bytes) -> ClearErrors:
        _check_size(cls, data, (0,))
        return cls()


Message = (
    Heartbeat
    | Estop
    | SetAxisState
    | EncoderEstimates
    | SetControllerMode
    | SetInputVel
    | BusVoltageCurrent
    | ClearErrors
)

#: command id -> message class.
MESSAGES: dict[int, type[Message]] = {
    cls.COMMAND_ID: cls
    for cls in (
        Heartbeat,
        Estop,
        SetAxisState,
        EncoderEstimates,
        SetControllerMode,
        SetInputVel,
        BusVoltageCurrent,
        ClearErrors,
    )
}

#: The messages a controller answers when the host sends a remote frame with their id.
REQUESTABLE: frozenset[type[Message]] = frozenset({Heartbeat, EncoderEstimates, BusVoltageCurrent})


@dataclass(frozen=True, slots=True)
class RemoteRequest:
    """Host -> controller: an RTR frame asking for one ``message`` (a class in REQUESTABLE)."""

    message: type[Message]

    def __post_init__(self) -> None:
        if self.message not in REQUESTABLE:
            names = ", ".join(sorted(c.__name__ for c in REQUESTABLE))
            raise EncodeError(
                f"a controller answers remote requests only for {names}, "
                f"not {getattr(self.message, '__name__', self.message)!r}"
            )

    @property
    def command_id(self) -> int:
        return self.message.COMMAND_ID

    @property
    def dlc(self) -> int:
        """The data length the answer will have, announced in the RTR frame's DLC."""
        return self.message.SIZE


# -- identifiers and whole frames ----------------------------------------------------------------


def arbitration_id(node_id: int, command_id: int) -> int:
    """The 11-bit identifier of ``command_id`` for ``node_id``. Raises ``EncodeError``."""
    _check_uint(node_id, "node_id", MAX_NODE_ID)
    _check_uint(command_id, "command_id", MAX_COMMAND_ID)
    return node_id << COMMAND_ID_BITS | command_id


def split_arbitration_id(arbitration_id: int) -> tuple[int, int]:
    """(node_id, command_id) of an 11-bit identifier. Raises ``CanFrameError`` above 0x7FF."""
    if (
        isinstance(arbitration_id, bool)
        or not isinstance(arbitration_id, int)
        or not 0 <= arbitration_id <= MAX_STANDARD_ID
    ):
        raise CanFrameError(f"CANSimple uses 11-bit standard identifiers 0..0x7FF, got {arbitration_id!r}")
    return arbitration_id >> COMMAND_ID_BITS, arbitration_id & MAX_COMMAND_ID


def encode(msg: Message | RemoteRequest, node_id: int) -> tuple[int, bytes, bool]:
    """``(arbitration_id, data, is_remote)`` for ``msg`` addressed to or sent by ``node_id``.

    Raises ``EncodeError`` for a node id outside 0..63, a field out of range, a non-finite
    float in a command, or an object that is not a CANSimple message.
    """
    if isinstance(msg, RemoteRequest):
        return arbitration_id(node_id, msg.command_id), b"", True
    command_id = getattr(type(msg), "COMMAND_ID", None)
    if not isinstance(command_id, int) or MESSAGES.get(command_id) is not type(msg):
        raise EncodeError(
            f"{msg!r} is not a CANSimple message; known: {', '.join(c.__name__ for c in MESSAGES.values())}"
        )
    return arbitration_id(node_id, msg.COMMAND_ID), msg.encode(), False


def decode(arbitration_id: int, data: bytes, is_remote: bool = False) -> tuple[int, Message | RemoteRequest]:
    """``(node_id, message)`` of one frame; a remote frame decodes to a ``RemoteRequest``.

    Raises ``CanFrameError`` for an identifier beyond 11 bits, an unknown command id, a remote
    frame for a message no controller answers, a data length that does not fit the message,
    or a non-finite float in a command.
    """
    node_id, command_id = split_arbitration_id(arbitration_id)
    cls = MESSAGES.get(command_id)
    if cls is None:
        raise CanFrameError(
            f"command id 0x{command_id:03X} (frame 0x{arbitration_id:03X}) is not one this codec knows", bytes(data)
        )
    if is_remote:
        if cls not in REQUESTABLE:
            raise CanFrameError(
                f"remote request for {cls.__name__} (frame 0x{arbitration_id:03X}), which no controller answers",
                bytes(data),
            )
        return node_id, RemoteRequest(cls)
    return node_id, cls.decode(bytes(data))
