"""Number codecs: round trips, the exact sign-magnitude layout, and refusal to wrap."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_proto import codecs
from firmware_proto.errors import DecodeError, EncodeError

PAIRS = [
    (codecs.encode_s16, codecs.decode_s16, -32767, 32767),
    (codecs.encode_u16, codecs.decode_u16, 0, 65535),
    (codecs.encode_s32, codecs.decode_s32, -(2**31 - 1), 2**31 - 1),
    (codecs.encode_u32, codecs.decode_u32, 0, 2**32 - 1),
    (codecs.encode_byte, codecs.decode_byte, 0, 255),
    (codecs.encode_bumper, codecs.decode_bumper, 0, 2**24 - 1),
]


@pytest.mark.parametrize("encode,decode,low,high", PAIRS, ids=[p[0].__name__ for p in PAIRS])
@given(data=st.data())
def test_round_trip(encode, decode, low, high, data):
    value = data.draw(st.integers(low, high))
    assert decode(encode(value)) == value


@pytest.mark.parametrize("encode,decode,low,high", PAIRS, ids=[p[0].__name__ for p in PAIRS])
@given(data=st.data())
def test_out_of_range_raises_instead_of_wrapping(encode, decode, low, high, data):
    value = data.draw(st.one_of(st.integers(max_value=low - 1), st.integers(min_value=high + 1)))
    with pytest.raises(EncodeError):
        encode(value)


def test_sign_magnitude_layout():
    assert codecs.encode_s16(-50) == bytes.fromhex("3280")
    assert codecs.encode_s16(100) == bytes.fromhex("6400")
    assert codecs.encode_s16(-32767) == bytes.fromhex("ffff")
    assert codecs.decode_s16(bytes.fromhex("0080")) == 0  # "negative zero"
    assert codecs.encode_s32(-1) == bytes.fromhex("01000080")


def test_forty_thousand_in_a_signed_16_bit_field_is_refused():
    with pytest.raises(EncodeError, match="40000"):
        codecs.encode_s16(40000)


def test_floats_and_strings_are_not_integers():
    for bad in (1.5, "7", None):
        with pytest.raises(EncodeError):
            codecs.encode_s16(bad)


class _IndexReturnsFloat:
    def __index__(self):
        return 2.0


def test_whole_number_takes_ints_and_numpy_integers_and_refuses_the_rest():
    import numpy as np

    assert codecs.whole_number(7) == 7
    assert codecs.whole_number(np.int16(-3)) == -3
    assert codecs.whole_number(True) == 1
    # A whole float is refused too: rounding is the caller's decision, never the codec's.
    for bad in (2.0, 1.5, "7", None, np.float64(3.0), _IndexReturnsFloat()):
        assert codecs.whole_number(bad) is None
    with pytest.raises(EncodeError, match="is not an integer"):
        codecs.encode_s16(_IndexReturnsFloat())


@given(st.lists(st.integers(0, 15), max_size=17))
def test_nibbles_round_trip_low_nibble_first(values):
    packed = codecs.encode_nibbles(values)
    assert codecs.decode_nibbles(packed, len(values)) == tuple(values)
    if len(values) >= 2:
        assert packed[0] == values[0] | values[1] << 4


def test_bumper_first_byte_least_significant():
    assert codecs.decode_bumper(bytes.fromhex("010200")) == 513


@given(st.binary(max_size=3), st.integers(0, 4))
def test_short_input_raises_decode_error(data, offset):
    for decode, size in ((codecs.decode_s16, 2), (codecs.decode_u32, 4), (codecs.decode_bumper, 3)):
        if len(data) - offset < size:
            with pytest.raises(DecodeError):
                decode(data, offset)
