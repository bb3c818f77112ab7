"""One typed, immutable message per Scout command and per reply (§5, §6).

Owns: the codec of every message a Scout uses, and the tables from type numbers to message
classes. Must never: do I/O, or guess: a payload that does not fit its type raises
``DecodeError``, a value that does not fit its field raises ``EncodeError``.

On a Scout the generic (translation, steering, turret) argument triple of AC, SP, PR, VM and
MV carries (right wheel, left wheel, unused) (§5.3, §14); field names say so.

Commands (host -> robot) are looked up in ``COMMANDS``; replies (robot -> host) in
``REPLIES``. Every command is answered with a reply of the same type number (§14), so the
state-returning types share one class, ``StateReply``, which carries its type.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import ClassVar

from firmware_proto import codecs
from firmware_proto.errors import DecodeError, EncodeError
from firmware_proto.framing import Frame, encode_frame
from firmware_proto.state import SONAR_COUNT, ScoutState


class MessageType:
    AC = 1
    SP = 2
    PR = 3
    PA = 4
    VM = 5
    CT = 6
    GS = 7
    NAK = 8
    ST = 9
    LP = 10
    TK = 11
    DP = 12
    ZR = 13
    CONF_IR = 14
    CONF_SN = 15
    CONF_CP = 16
    CONF_LS = 17
    CONF_TM = 18
    GET_IR = 19
    GET_SN = 20
    GET_RC = 21
    GET_RV = 22
    GET_RA = 23
    GET_CP = 24
    GET_LS = 25
    SETUP_LS = 26
    GET_BP = 27
    CONF_SG = 28
    GET_SG = 29
    DA = 30
    WS = 31
    CONF_SER = 35
    MV = 43
    SPECIAL = 128


#: Types a Scout does not support (§14): the controller answers them with a NAK.
UNSUPPORTED_ON_SCOUT = frozenset(
    {
        MessageType.PA,
        MessageType.CT,
        MessageType.TK,
        MessageType.CONF_IR,
        MessageType.CONF_CP,
        MessageType.CONF_LS,
        MessageType.CONF_SG,
        MessageType.GET_IR,
        MessageType.GET_CP,
        MessageType.GET_LS,
        MessageType.GET_SG,
    }
)

#: Reply types decoded as a full state package (§5): every state-returning command type.
STATE_REPLY_TYPES = frozenset(
    {
        MessageType.AC,
        MessageType.SP,
        MessageType.PR,
        MessageType.PA,
        MessageType.VM,
        MessageType.MV,
        MessageType.CT,
        MessageType.GS,
        MessageType.ST,
        MessageType.LP,
        MessageType.DP,
        MessageType.DA,
        MessageType.WS,
        MessageType.ZR,
        MessageType.TK,
        MessageType.CONF_IR,
        MessageType.CONF_SN,
        MessageType.CONF_LS,
        MessageType.CONF_TM,
        MessageType.CONF_SG,
        MessageType.CONF_SER,
        MessageType.SETUP_LS,
    }
)

#: The standard firing order used by every Scout driver (§10.4).
STANDARD_SONAR_ORDER = (0, 2, 15, 1, 14, 3, 13, 4, 12, 5, 11, 6, 10, 7, 9, 8)
SONAR_ORDER_END = 255


class MVMode:
    IGNORE = 0
    VM = 1
    PR = 2
    LP = 3
    AC = 4
    SP = 5
    PA = 6
    TQ = 7
    MT = 8


def _expect_length(cls: type, payload: bytes, size: int) -> None:
    if len(payload) != size:
        raise DecodeError(f"{cls.__name__} payload must be {size} bytes, got {len(payload)}")


@dataclass(frozen=True, slots=True)
class Message:
    """Base of every message: ``TYPE``, ``payload()``, ``decode_payload()``, ``to_bytes()``."""

    TYPE: ClassVar[int]

    def payload(self) -> bytes:
        return b""

    @classmethod
    def decode_payload(cls, payload: bytes) -> Message:
        _expect_length(cls, payload, 0)
        return cls()

    def to_bytes(self) -> bytes:
        """The whole frame. Raises ``EncodeError`` before building anything that does not fit."""
        return encode_frame(self.frame_type, self.payload())

    @property
    def frame_type(self) -> int:
        return self.TYPE


# -- commands with three 16-bit axis values -------------------------------------------------
@dataclass(frozen=True, slots=True)
class _AxisTriple(Message):
    right_wheel: int
    left_wheel: int
    unused: int = 0
    _SIGNED: ClassVar[bool] = True

    def payload(self) -> bytes:
        enc = codecs.encode_s16 if self._SIGNED else codecs.encode_u16
        name = type(self).__name__
        return (
            enc(self.right_wheel, f"{name}.right_wheel")
            + enc(self.left_wheel, f"{name}.left_wheel")
            + enc(self.unused, f"{name}.unused")
        )

    @classmethod
    def decode_payload(cls, payload: bytes) -> Message:
        _expect_length(cls, payload, 6)
        dec = codecs.decode_s16 if cls._SIGNED else codecs.decode_u16
        return cls(dec(payload, 0), dec(payload, 2), dec(payload, 4))


@dataclass(frozen=True, slots=True)
class AC(_AxisTriple):
    """Set wheel accelerations (0.1 in/s^2) for VM and PR motions."""

    TYPE: ClassVar[int] = MessageType.AC
    _SIGNED: ClassVar[bool] = False


@dataclass(frozen=True, slots=True)
class SP(_AxisTriple):
    """Set wheel speeds (0.1 in/s) used by PR motions; does not move the robot."""

    TYPE: ClassVar[int] = MessageType.SP
    _SIGNED: ClassVar[bool] = False


@dataclass(frozen=True, slots=True)
class PR(_AxisTriple):
    """Move each wheel by a relative distance (0.1 in) at the SP speeds."""

    TYPE: ClassVar[int] = MessageType.PR


@dataclass(frozen=True, slots=True)
class VM(_AxisTriple):
    """Run each wheel at a velocity (0.1 in/s) until replaced or the watchdog expires."""

    TYPE: ClassVar[int] = MessageType.VM


@dataclass(frozen=True, slots=True)
class MV(Message):
    """Per-axis generalised motion: (mode, value) for right wheel, left wheel, unused axis."""

    TYPE: ClassVar[int] = MessageType.MV
    right_mode: int
    right_value: int
    left_mode: int = MVMode.IGNORE
    left_value: int = 0
    unused_mode: int = MVMode.IGNORE
    unused_value: int = 0

    def payload(self) -> bytes:
        parts = []
        for axis in ("right", "left", "unused"):
            parts.append(codecs.encode_u16(getattr(self, f"{axis}_mode"), f"MV.{axis}_mode"))
            parts.append(codecs.encode_s16(getattr(self, f"{axis}_value"), f"MV.{axis}_value"))
        return b"".join(parts)

    @classmethod
    def decode_payload(cls, payload: bytes) -> MV:
        _expect_length(cls, payload, 12)
        v = [
            codecs.decode_u16(payload, 4 * i) if j == 0 else codecs.decode_s16(payload, 4 * i + 2)
            for i in range(3)
            for j in range(2)
        ]
        return cls(*v)


# -- commands without payload -------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class GS(Message):
    """Get state."""

    TYPE: ClassVar[int] = MessageType.GS


@dataclass(frozen=True, slots=True)
class ST(Message):
    """Stop and hold position."""

    TYPE: ClassVar[int] = MessageType.ST


@dataclass(frozen=True, slots=True)
class LP(Message):
    """Limp: motors off, position not held."""

    TYPE: ClassVar[int] = MessageType.LP


@dataclass(frozen=True, slots=True)
class ZR(Message):
    """Zero: on a Scout, reset x, y and heading to 0 (§14)."""

    TYPE: ClassVar[int] = MessageType.ZR


@dataclass(frozen=True, slots=True)
class GET_SN(Message):
    TYPE: ClassVar[int] = MessageType.GET_SN


@dataclass(frozen=True, slots=True)
class GET_RC(Message):
    TYPE: ClassVar[int] = MessageType.GET_RC


@dataclass(frozen=True, slots=True)
class GET_RV(Message):
    TYPE: ClassVar[int] = MessageType.GET_RV


@dataclass(frozen=True, slots=True)
class GET_RA(Message):
    TYPE: ClassVar[int] = MessageType.GET_RA


@dataclass(frozen=True, slots=True)
class GET_BP(Message):
    TYPE: ClassVar[int] = MessageType.GET_BP


# -- commands with small payloads ---------------------------------------------------------
@dataclass(frozen=True, slots=True)
class DP(Message):
    """Redefine the odometry position (0.1 in)."""

    TYPE: ClassVar[int] = MessageType.DP
    x_tenth_in: int
    y_tenth_in: int

    def payload(self) -> bytes:
        return codecs.encode_s16(self.x_tenth_in, "DP.x_tenth_in") + codecs.encode_s16(self.y_tenth_in, "DP.y_tenth_in")

    @classmethod
    def decode_payload(cls, payload: bytes) -> DP:
        _expect_length(cls, payload, 4)
        return cls(codecs.decode_s16(payload, 0), codecs.decode_s16(payload, 2))


@dataclass(frozen=True, slots=True)
class DA(Message):
    """Redefine the heading (0.1 degree); the turret angle is unused on a Scout."""

    TYPE: ClassVar[int] = MessageType.DA
    heading_tenth_deg: int
    turret_tenth_deg: int = 0

    def payload(self) -> bytes:
        return codecs.encode_s16(self.heading_tenth_deg, "DA.heading_tenth_deg") + codecs.encode_s16(
            self.turret_tenth_deg, "DA.turret_tenth_deg"
        )

    @classmethod
    def decode_payload(cls, payload: bytes) -> DA:
        _expect_length(cls, payload, 4)
        return cls(codecs.decode_s16(payload, 0), codecs.decode_s16(payload, 2))


@dataclass(frozen=True, slots=True)
class WS(Message):
    """Wait until the selected wheels stop, or until ``timeout_s`` passes."""

    TYPE: ClassVar[int] = MessageType.WS
    right_wheel: bool
    left_wheel: bool
    unused: bool = False
    timeout_s: int = 0

    def payload(self) -> bytes:
        return bytes(
            (int(bool(self.right_wheel)), int(bool(self.left_wheel)), int(bool(self.unused)))
        ) + codecs.encode_byte(self.timeout_s, "WS.timeout_s")

    @classmethod
    def decode_payload(cls, payload: bytes) -> WS:
        _expect_length(cls, payload, 4)
        return cls(bool(payload[0]), bool(payload[1]), bool(payload[2]), payload[3])


@dataclass(frozen=True, slots=True)
class CONF_TM(Message):
    """Set the controller's motion watchdog in seconds (0 disables it)."""

    TYPE: ClassVar[int] = MessageType.CONF_TM
    timeout_s: int

    def payload(self) -> bytes:
        return codecs.encode_byte(self.timeout_s, "CONF_TM.timeout_s")

    @classmethod
    def decode_payload(cls, payload: bytes) -> CONF_TM:
        _expect_length(cls, payload, 1)
        return cls(payload[0])


@dataclass(frozen=True, slots=True)
class CONF_SN(Message):
    """Configure the sonar ring: one firing every ``rate_4ms`` x 4 ms, in ``order``.

    ``order`` is always 16 bytes on the wire; 255 ends the order and an order beginning with
    255 turns the ring off. A shorter order given here is ended with 255 and padded with 0.
    """

    TYPE: ClassVar[int] = MessageType.CONF_SN
    rate_4ms: int
    order: tuple[int, ...] = STANDARD_SONAR_ORDER

    def __post_init__(self) -> None:
        order = tuple(self.order)
        if len(order) > SONAR_COUNT:
            raise EncodeError(f"CONF_SN.order: at most {SONAR_COUNT} entries, got {len(order)}")
        for entry in order:
            if entry != SONAR_ORDER_END and not 0 <= entry < SONAR_COUNT:
                raise EncodeError(f"CONF_SN.order: {entry} is neither a sonar number 0..15 nor 255")
        if len(order) < SONAR_COUNT:
            order = order + (SONAR_ORDER_END,) + (0,) * (SONAR_COUNT - len(order) - 1)
        object.__setattr__(self, "order", order)

    @classmethod
    def ring_off(cls, rate_4ms: int = 15) -> CONF_SN:
        return cls(rate_4ms, (SONAR_ORDER_END,) + (0,) * (SONAR_COUNT - 1))

    @property
    def firing_order(self) -> tuple[int, ...]:
        """The sonars that fire, in order (everything before the first 255)."""
        out = []
        for entry in self.order:
            if entry == SONAR_ORDER_END:
                break
            out.append(entry)
        return tuple(out)

    def payload(self) -> bytes:
        return codecs.encode_byte(self.rate_4ms, "CONF_SN.rate_4ms") + bytes(self.order)

    @classmethod
    def decode_payload(cls, payload: bytes) -> CONF_SN:
        _expect_length(cls, payload, 17)
        try:
            return cls(payload[0], tuple(payload[1:]))
        except EncodeError as exc:
            raise DecodeError(str(exc)) from exc


@dataclass(frozen=True, slots=True)
class CONF_SER(Message):
    """Ask the controller to change a serial port's baud rate (port meaning undocumented)."""

    TYPE: ClassVar[int] = MessageType.CONF_SER
    port: int
    baud: int

    def payload(self) -> bytes:
        return codecs.encode_byte(self.port, "CONF_SER.port") + codecs.encode_u16(self.baud, "CONF_SER.baud")

    @classmethod
    def decode_payload(cls, payload: bytes) -> CONF_SER:
        _expect_length(cls, payload, 3)
        return cls(payload[0], codecs.decode_u16(payload, 1))


@dataclass(frozen=True, slots=True)
class SPECIAL(Message):
    """A user packet, sent verbatim: u16 user length (whole buffer), serial, type, data."""

    TYPE: ClassVar[int] = MessageType.SPECIAL
    user_packet: bytes

    def payload(self) -> bytes:
        return bytes(self.user_packet)

    @classmethod
    def decode_payload(cls, payload: bytes) -> SPECIAL:
        return cls(bytes(payload))


# -- replies --------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class StateReply(Message):
    """A state package answering a state-returning command; ``reply_type`` echoes its type."""

    TYPE: ClassVar[int] = MessageType.GS
    reply_type: int
    state: ScoutState

    @property
    def frame_type(self) -> int:
        return self.reply_type

    def payload(self) -> bytes:
        return self.state.encode()

    @classmethod
    def decode_typed(cls, frame_type: int, payload: bytes) -> StateReply:
        return cls(frame_type, ScoutState.decode(payload))


@dataclass(frozen=True, slots=True)
class NAK(Message):
    """Negative acknowledgement: the controller did not do what was asked."""

    TYPE: ClassVar[int] = MessageType.NAK

    @classmethod
    def decode_payload(cls, payload: bytes) -> NAK:
        # No source defines a NAK payload; the client parses none, so any payload is tolerated.
        return cls()


@dataclass(frozen=True, slots=True)
class SonarReply(Message):
    """GET_SN reply: the 16 sonar ranges (inches) and the controller time."""

    TYPE: ClassVar[int] = MessageType.GET_SN
    sonar_ranges_in: tuple[int, ...]
    controller_time_ms: int

    def payload(self) -> bytes:
        if len(self.sonar_ranges_in) != SONAR_COUNT:
            raise EncodeError(f"SonarReply needs {SONAR_COUNT} readings")
        return b"".join(codecs.encode_byte(r, "sonar") for r in self.sonar_ranges_in) + codecs.encode_u32(
            self.controller_time_ms, "controller_time_ms"
        )

    @classmethod
    def decode_payload(cls, payload: bytes) -> SonarReply:
        _expect_length(cls, payload, SONAR_COUNT + 4)
        return cls(tuple(payload[:SONAR_COUNT]), codecs.decode_u32(payload, SONAR_COUNT))


@dataclass(frozen=True, slots=True)
class ConfigurationReply(Message):
    """GET_RC reply: x, y (0.1 in), heading and turret (0.1 degree); no time."""

    TYPE: ClassVar[int] = MessageType.GET_RC
    x_tenth_in: int
    y_tenth_in: int
    heading_tenth_deg: int
    turret_tenth_deg: int = 0

    def payload(self) -> bytes:
        return b"".join(codecs.encode_s16(getattr(self, f.name), f.name) for f in fields(self))

    @classmethod
    def decode_payload(cls, payload: bytes) -> ConfigurationReply:
        _expect_length(cls, payload, 8)
        return cls(*(codecs.decode_s16(payload, 2 * i) for i in range(4)))


@dataclass(frozen=True, slots=True)
class VelocityReply(Message):
    """GET_RV reply: right and left wheel speeds (0.1 in/s) and the unused third axis."""

    TYPE: ClassVar[int] = MessageType.GET_RV
    right_wheel_speed: int
    left_wheel_speed: int
    unused: int = 0

    def payload(self) -> bytes:
        return b"".join(codecs.encode_s16(getattr(self, f.name), f.name) for f in fields(self))

    @classmethod
    def decode_payload(cls, payload: bytes) -> VelocityReply:
        _expect_length(cls, payload, 6)
        return cls(*(codecs.decode_s16(payload, 2 * i) for i in range(3)))


@dataclass(frozen=True, slots=True)
class AccelerationReply(Message):
    """GET_RA reply. The layout is undocumented; this project mirrors GET_RV (3 x s16,
    0.1 in/s^2), which the Nomadic client never parses (§6)."""

    TYPE: ClassVar[int] = MessageType.GET_RA
    right_wheel_accel: int
    left_wheel_accel: int
    unused: int = 0

    def payload(self) -> bytes:
        return b"".join(codecs.encode_s16(getattr(self, f.name), f.name) for f in fields(self))

    @classmethod
    def decode_payload(cls, payload: bytes) -> AccelerationReply:
        _expect_length(cls, payload, 6)
        return cls(*(codecs.decode_s16(payload, 2 * i) for i in range(3)))


@dataclass(frozen=True, slots=True)
class BumperReply(Message):
    """GET_BP reply: the 24-bit bumper vector (Scout byte order) and the controller time."""

    TYPE: ClassVar[int] = MessageType.GET_BP
    bumper: int
    controller_time_ms: int

    def payload(self) -> bytes:
        return codecs.encode_bumper(self.bumper) + codecs.encode_u32(self.controller_time_ms, "controller_time_ms")

    @classmethod
    def decode_payload(cls, payload: bytes) -> BumperReply:
        _expect_length(cls, payload, 7)
        return cls(codecs.decode_bumper(payload, 0), codecs.decode_u32(payload, 3))


@dataclass(frozen=True, slots=True)
class SpecialReply(Message):
    """SPECIAL reply: the user reply buffer (its first two bytes are its own length)."""

    TYPE: ClassVar[int] = MessageType.SPECIAL
    user_packet: bytes

    def payload(self) -> bytes:
        return bytes(self.user_packet)

    @classmethod
    def decode_payload(cls, payload: bytes) -> SpecialReply:
        return cls(bytes(payload))


# -- tables ---------------------------------------------------------------------------------
COMMANDS: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (
        AC,
        SP,
        PR,
        VM,
        MV,
        GS,
        ST,
        LP,
        DP,
        DA,
        ZR,
        WS,
        CONF_SN,
        CONF_TM,
        CONF_SER,
        GET_SN,
        GET_RC,
        GET_RV,
        GET_RA,
        GET_BP,
        SPECIAL,
    )
}

REPLIES: dict[int, type[Message]] = {
    **{t: StateReply for t in STATE_REPLY_TYPES},
    MessageType.NAK: NAK,
    MessageType.GET_SN: SonarReply,
    MessageType.GET_RC: ConfigurationReply,
    MessageType.GET_RV: VelocityReply,
    MessageType.GET_RA: AccelerationReply,
    MessageType.GET_BP: BumperReply,
    MessageType.SPECIAL: SpecialReply,
}


def _decode(table: dict[int, type[Message]], frame: Frame, direction: str) -> Message:
    cls = table.get(frame.type)
    if cls is None:
        raise DecodeError(f"unknown {direction} type {frame.type}")
    if cls is StateReply:
        return StateReply.decode_typed(frame.type, frame.payload)
    return cls.decode_payload(frame.payload)


def decode_command(frame: Frame) -> Message:
    """Decode a host -> robot frame. Raises ``DecodeError`` for an unknown type or bad payload."""
    return _decode(COMMANDS, frame, "command")


def decode_reply(frame: Frame) -> Message:
    """Decode a robot -> host frame. Raises ``DecodeError`` for an unknown type or bad payload."""
    return _decode(REPLIES, frame, "reply")
