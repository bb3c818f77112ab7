"""Fuzzing the frame finder and every decoder with a fixed budget: only ScoutError may escape.

The budget is a fixed number of deterministic random inputs (seeded), so CI runs the same
inputs every time; hypothesis adds shrinking examples on top. Inputs that once crashed a
decoder are kept in REGRESSIONS, named after what they caught.
"""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto import messages as m
from firmware_proto.errors import ScoutError
from firmware_proto.framing import Frame, FrameFinder, decode_frame, encode_frame
from firmware_proto.state import ScoutState

FUZZ_BUDGET = 20_000

REGRESSIONS = {
    # A lone start byte followed by a length that reaches past the input held frames back.
    "false_start_holds_frames": b"\x01\x01\x02\x00\x00\x03\x5c",
    # CONF_SN with a sonar number above 15 inside an otherwise valid frame.
    "conf_sn_bad_order_entry": encode_frame(15, bytes([15, 99] + [0] * 15)),
    # A state package one byte short (the C client would read stale bytes).
    "short_state_package": encode_frame(7, bytes(41)),
}


def exercise(data: bytes) -> None:
    """Push ``data`` through every entry point that takes untrusted bytes."""
    finder = FrameFinder(max_length=600)
    events = finder.feed(data) + finder.flush()
    assert finder.pending == 0
    for event in events:
        assert isinstance(event, (Frame, ScoutError))
        if isinstance(event, Frame):
            for decode in (m.decode_command, m.decode_reply):
                try:
                    decode(event)
                except ScoutError:
                    pass
    for call in (
        lambda: decode_frame(data),
        lambda: ScoutState.decode(data),
        lambda: m.decode_command(Frame(data[0] if data else 0, data[1:])),
        lambda: m.decode_reply(Frame(data[0] if data else 0, data[1:])),
    ):
        try:
            call()
        except ScoutError:
            pass


def _random_input(rng: random.Random) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(64)))
    # Valid frames of real types, then mutated: far more likely to reach the decoders.
    frame_type = rng.choice(sorted(set(m.COMMANDS) | set(m.REPLIES)) + [rng.randrange(256)])
    frame = bytearray(encode_frame(frame_type, bytes(rng.randrange(256) for _ in range(rng.randrange(50)))))
    for _ in range(rng.randrange(3)):
        frame[rng.randrange(len(frame))] = rng.randrange(256)
    if kind == 2:
        frame[4:4] = bytes(rng.randrange(256) for _ in range(rng.randrange(5)))
    if kind == 3 and len(frame) > 4:
        # fix up the checksum so the mutated payload reaches the message decoders
        frame[-2] = sum(frame[:-2]) & 0xFF
    return bytes(frame)


def test_regression_inputs():
    for data in REGRESSIONS.values():
        exercise(data)


def test_fixed_budget_random_fuzz():
    rng = random.Random(20261213)
    for _ in range(FUZZ_BUDGET):
        exercise(_random_input(rng))


@given(st.binary(max_size=200))
@settings(max_examples=500)
def test_hypothesis_fuzz(data):
    exercise(data)
