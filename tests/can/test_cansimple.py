"""CANSimple codec: golden frames worked out by hand from the message list, refusals, and
round trips over every message."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_proto.errors import EncodeError, ScoutError
from odrive_proto import cansimple as cs
from odrive_proto.cansimple import (
    BusVoltageCurrent,
    CanFrameError,
    ClearErrors,
    EncoderEstimates,
    Estop,
    Heartbeat,
    RemoteRequest,
    SetAxisState,
    SetControllerMode,
    SetInputVel,
)

# (message, node, id, data hex, is_remote): ids are node << 5 | command, floats IEEE-754 LE.
GOLDEN = [
    (SetInputVel(-2.5, 0.25), 1, 0x02D, "00 00 20 c0 00 00 80 3e", False),
    (SetAxisState(8), 3, 0x067, "08 00 00 00", False),
    (SetAxisState(1), 0, 0x007, "01 00 00 00", False),
    (SetControllerMode(2, 1), 2, 0x04B, "02 00 00 00 01 00 00 00", False),
    (Heartbeat(0x4000, 8, 0, 1), 0x3F, 0x7E1, "00 40 00 00 08 00 01 00", False),
    (EncoderEstimates(1.0, -0.5), 1, 0x029, "00 00 80 3f 00 00 00 bf", False),
    (BusVoltageCurrent(24.0, 1.5), 4, 0x097, "00 00 c0 41 00 00 c0 3f", False),
    (Estop(), 5, 0x0A2, "", False),
    (ClearErrors(), 2, 0x058, "", False),
    (RemoteRequest(EncoderEstimates), 1, 0x029, "", True),
    (RemoteRequest(BusVoltageCurrent), 1, 0x037, "", True),
]


@pytest.mark.parametrize("msg,node,frame_id,data_hex,remote", GOLDEN, ids=[type(g[0]).__name__ for g in GOLDEN])
def test_golden_frames_encode_and_decode(msg, node, frame_id, data_hex, remote):
    data = bytes.fromhex(data_hex)
    assert cs.encode(msg, node) == (frame_id, data, remote)
    assert cs.decode(frame_id, data, remote) == (node, msg)


def test_heartbeat_of_seven_bytes_is_accepted():
    assert cs.decode(0x021, bytes.fromhex("00 00 00 00 08 00 01"), False) == (1, Heartbeat(0, 8, 0, 1))


def test_remote_request_announces_the_answer_length():
    assert RemoteRequest(EncoderEstimates).dlc == 8


def test_errors_belong_to_the_scout_tree():
    assert issubclass(CanFrameError, ScoutError)


@pytest.mark.parametrize(
    "frame_id,data,remote,what",
    [
        (0x02D, bytes(7), False, "needs 8"),
        (0x02D, bytes(9), False, "needs 8"),
        (0x022, b"\x00", False, "Estop needs 0"),
        (0x021, bytes(6), False, "needs 7 or 8"),
        (0x03F, bytes(8), False, "not one this codec knows"),
        (0x800, bytes(8), False, "11-bit"),
        (-1, b"", False, "11-bit"),
        (0x02D, b"", True, "no controller answers"),
        (0x02D, struct.pack("<ff", math.nan, 0.0), False, "finite"),
        (0x02D, struct.pack("<ff", 1.0, math.inf), False, "finite"),
    ],
)
def test_bad_frames_are_refused_with_a_reason(frame_id, data, remote, what):
    with pytest.raises(CanFrameError, match=what):
        cs.decode(frame_id, data, remote)


def test_telemetry_may_carry_nan():
    _, msg = cs.decode(0x029, struct.pack("<ff", math.nan, 0.0), False)
    assert math.isnan(msg.pos_turns)


@pytest.mark.parametrize(
    "msg,node,what",
    [
        (SetInputVel(math.nan), 1, "finite"),
        (SetInputVel(1.0, -math.inf), 1, "finite"),
        (SetInputVel(1e39), 1, "float32"),
        (SetInputVel("fast"), 1, "number"),
        (SetAxisState(-1), 1, "0..4294967295"),
        (SetAxisState(2**32), 1, "0..4294967295"),
        (SetAxisState(8.0), 1, "whole number"),
        (Heartbeat(0, 256), 1, "0..255"),
        (SetInputVel(1.0), 64, "node_id"),
        (SetInputVel(1.0), -1, "node_id"),
    ],
)
def test_unencodable_values_are_refused(msg, node, what):
    with pytest.raises(EncodeError, match=what):
        cs.encode(msg, node)


def test_only_requestable_messages_make_remote_requests():
    with pytest.raises(EncodeError, match="remote requests only"):
        RemoteRequest(SetInputVel)


def test_foreign_objects_are_not_encoded():
    with pytest.raises(EncodeError, match="not a CANSimple message"):
        cs.encode(object(), 1)


def test_every_command_id_in_the_table_is_the_class_own():
    assert all(cid == cls.COMMAND_ID for cid, cls in cs.MESSAGES.items())


# -- properties ------------------------------------------------------------------------------

nodes = st.integers(0, cs.MAX_NODE_ID)
u32 = st.integers(0, 2**32 - 1)
u8 = st.integers(0, 255)
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
f32_any = st.floats(width=32)

messages = st.one_of(
    st.builds(Heartbeat, u32, u8, u8, u8),
    st.just(Estop()),
    st.builds(SetAxisState, u32),
    st.builds(EncoderEstimates, f32, f32),
    st.builds(SetControllerMode, u32, u32),
    st.builds(SetInputVel, f32, f32),
    st.builds(BusVoltageCurrent, f32, f32),
    st.just(ClearErrors()),
    st.sampled_from([RemoteRequest(c) for c in cs.REQUESTABLE]),
)


@given(messages, nodes)
def test_round_trip(msg, node):
    frame_id, data, remote = cs.encode(msg, node)
    assert 0 <= frame_id <= 0x7FF and len(data) <= 8
    assert cs.decode(frame_id, data, remote) == (node, msg)


@given(f32_any, f32_any, nodes)
def test_telemetry_round_trips_bit_for_bit(pos, vel, node):
    frame_id, data, _ = cs.encode(EncoderEstimates(pos, vel), node)
    _, back = cs.decode(frame_id, data)
    assert struct.pack("<ff", back.pos_turns, back.vel_turns_s) == data


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_any_standard_frame_decodes_or_is_refused_cleanly(frame_id, data, remote):
    try:
        node, msg = cs.decode(frame_id, data, remote)
    except CanFrameError:
        return
    assert cs.encode(msg, node)[0] == frame_id
