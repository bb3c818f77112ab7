"""Number codecs of the Scout wire format (§3 of the protocol reference).

Owns: sign-magnitude 16/32-bit, unsigned 16/32-bit, byte, IR-nibble and bumper-vector
encodings. Must never: wrap, truncate or take absolute values the way the C client does.
Every encoder checks its value first and raises ``EncodeError`` before building anything;
every decoder checks it was given enough bytes and raises ``DecodeError`` otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import index

from firmware_proto.errors import DecodeError, EncodeError

S16_LIMIT = 0x7FFF
S32_LIMIT = 0x7FFF_FFFF
BUMPER_LIMIT = 0xFF_FFFF


def whole_number(value: object) -> int | None:
    """``value`` as an int when it is one (bools and numpy integers too), else None.

    Floats are refused on purpose, even whole ones: rounding is the caller's decision.
    """
    if type(value) is int:  # the common case, at once
        return value
    # What `isinstance(value, typing.SupportsIndex)` asks, at a tenth of its cost (8 us a call,
    # five calls a VM exchange: a fifth of the driver's CPU per cycle in bench/link_rate.py).
    if not hasattr(type(value), "__index__"):
        return None
    try:
        return index(value)  # type: ignore[arg-type]  # __index__ is checked above, at run time
    except TypeError:  # an __index__ that returns something other than an int
        return None


def _as_int(value: object, field: str) -> int:
    v = whole_number(value)
    if v is None:
        raise EncodeError(f"{field}: {value!r} is not an integer")
    return v


def _check_range(value: int, low: int, high: int, field: str) -> None:
    if not low <= value <= high:
        raise EncodeError(f"{field}: {value} does not fit ({low}..{high})")


def _need(data: bytes, offset: int, size: int, what: str) -> None:
    if offset < 0 or len(data) - offset < size:
        raise DecodeError(f"{what}: need {size} bytes at offset {offset}, have {max(0, len(data) - offset)}")


def encode_s16(value: int, field: str = "s16") -> bytes:
    """Sign-magnitude 16-bit, little-endian: bit 15 is the sign (not two's complement)."""
    v = _as_int(value, field)
    _check_range(v, -S16_LIMIT, S16_LIMIT, field)
    magnitude = -v if v < 0 else v
    return bytes((magnitude & 0xFF, (magnitude >> 8) | (0x80 if v < 0 else 0)))


def decode_s16(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 2, "s16")
    low, high = data[offset], data[offset + 1]
    if high & 0x80:
        return -(((high & 0x7F) << 8) | low)
    return (high << 8) | low


def encode_u16(value: int, field: str = "u16") -> bytes:
    v = _as_int(value, field)
    _check_range(v, 0, 0xFFFF, field)
    return bytes((v & 0xFF, v >> 8))


def decode_u16(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 2, "u16")
    return data[offset] | (data[offset + 1] << 8)


def encode_s32(value: int, field: str = "s32") -> bytes:
    """Sign-magnitude 32-bit, little-endian: bit 31 is the sign."""
    v = _as_int(value, field)
    _check_range(v, -S32_LIMIT, S32_LIMIT, field)
    word = (-v | 0x8000_0000) if v < 0 else v
    return word.to_bytes(4, "little")


def decode_s32(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 4, "s32")
    word = int.from_bytes(data[offset : offset + 4], "little")
    magnitude = word & S32_LIMIT
    return -magnitude if word & 0x8000_0000 else magnitude


def encode_u32(value: int, field: str = "u32") -> bytes:
    v = _as_int(value, field)
    _check_range(v, 0, 0xFFFF_FFFF, field)
    return v.to_bytes(4, "little")


def decode_u32(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 4, "u32")
    return int.from_bytes(data[offset : offset + 4], "little")


def encode_byte(value: int, field: str = "byte") -> bytes:
    v = _as_int(value, field)
    _check_range(v, 0, 0xFF, field)
    return bytes((v,))


def decode_byte(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 1, "byte")
    return data[offset]


def encode_nibbles(values: Sequence[int], field: str = "nibbles") -> bytes:
    """Pack 4-bit readings two per byte, first reading in the low nibble."""
    checked = [_as_int(v, field) for v in values]
    for v in checked:
        _check_range(v, 0, 0xF, field)
    if len(checked) % 2:
        checked.append(0)
    return bytes(checked[i] | (checked[i + 1] << 4) for i in range(0, len(checked), 2))


def decode_nibbles(data: bytes, count: int, offset: int = 0) -> tuple[int, ...]:
    _need(data, offset, (count + 1) // 2, "nibbles")
    out = []
    for i in range(count):
        byte = data[offset + i // 2]
        out.append(byte >> 4 if i % 2 else byte & 0xF)
    return tuple(out)


def encode_bumper(value: int, field: str = "bumper") -> bytes:
    """Scout bumper vector: three bytes, first byte least significant."""
    v = _as_int(value, field)
    _check_range(v, 0, BUMPER_LIMIT, field)
    return v.to_bytes(3, "little")


def decode_bumper(data: bytes, offset: int = 0) -> int:
    _need(data, offset, 3, "bumper")
    return int.from_bytes(data[offset : offset + 3], "little")
