"""Frame finder properties: every intact frame recovered in order, nothing corrupt accepted,
bounded memory, whatever garbage and chunking surround the frames."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_proto.errors import BadEndError, BadLengthError, ChecksumError, FrameError
from firmware_proto.framing import (
    END,
    START,
    Frame,
    FrameFinder,
    decode_frame,
    encode_frame,
)

frames = st.builds(lambda t, p: encode_frame(t, p), st.integers(0, 255), st.binary(max_size=60))
# Garbage that likes to look like frame starts: many 0x01 and 0x5C bytes.
garbage = st.lists(st.sampled_from([START, END, 0x00, 0x2C, 0xFF, 0x07]) | st.integers(0, 255), max_size=40).map(bytes)


def feed_in_chunks(finder: FrameFinder, stream: bytes, cuts: list[int]) -> list:
    out, last = [], 0
    for cut in sorted(set(c % (len(stream) + 1) for c in cuts)) + [len(stream)]:
        out += finder.feed(stream[last:cut])
        last = cut
    return out


@given(st.lists(st.tuples(garbage, frames), max_size=12), garbage, st.lists(st.integers(0, 10_000), max_size=20))
@settings(max_examples=300)
def test_intact_frames_recovered_in_order_through_garbage_and_any_chunking(pairs, tail, cuts):
    stream = b"".join(g + f for g, f in pairs) + tail
    finder = FrameFinder()
    events = feed_in_chunks(finder, stream, cuts) + finder.flush()
    assert finder.pending == 0
    found = [e.raw for e in events if isinstance(e, Frame)]
    wanted = [f for _, f in pairs]
    # Garbage may by chance form a valid frame of its own (1 in 65536 per candidate); every
    # intact frame must still appear, in order, as a subsequence.
    it = iter(found)
    assert all(any(f == g for g in it) for f in wanted)
    for frame_bytes in found:
        decode_frame(frame_bytes)  # every accepted frame is valid
    assert finder.pending <= finder.max_frame_size


@given(frames, st.integers(0, 200), st.integers(1, 255))
def test_a_corrupted_frame_is_never_accepted(frame, position, flip):
    position %= len(frame)
    corrupted = bytearray(frame)
    corrupted[position] ^= flip
    events = FrameFinder().feed(bytes(corrupted) + b"\x00" * 70)
    accepted = [e for e in events if isinstance(e, Frame)]
    # A single byte change cannot keep both the 8-bit sum and the end byte right, except when it
    # only touches the LENGTH so that a shorter frame ends on a valid checksum + 5C by chance.
    for frame_seen in accepted:
        assert frame_seen.raw != bytes(corrupted) or decode_frame(frame_seen.raw)


def test_single_byte_flips_in_payload_or_checksum_are_all_caught():
    frame = encode_frame(7, bytes(range(42)))
    for position in range(3, len(frame) - 1):
        for flip in (1, 0x80, 0xFF):
            corrupted = bytearray(frame)
            corrupted[position] ^= flip
            events = FrameFinder().feed(bytes(corrupted))
            assert not any(isinstance(e, Frame) for e in events), (position, flip)


def test_resync_rescans_from_the_byte_after_a_false_start():
    good = encode_frame(7, b"\x10\x11")
    # A false start claiming a length that swallows the real frame.
    false_start = bytes((START, 20, 0, 7))
    finder = FrameFinder()
    events = finder.feed(false_start + good + b"\x00" * 20)
    assert [e.raw for e in events if isinstance(e, Frame)] == [good]
    assert finder.counters.resyncs >= 1


def test_typed_errors_and_counters():
    finder = FrameFinder(max_length=100)
    good = encode_frame(7, b"")
    bad_sum = bytearray(good)
    bad_sum[-2] ^= 1
    bad_end = bytearray(encode_frame(7, b""))
    bad_end[-1] = 0x00
    bad_end[-2] = sum(bad_end[:-2]) & 0xFF
    absurd = bytes((START, 0xFF, 0xFF))
    events = finder.feed(bytes(bad_sum) + bytes(bad_end) + absurd + b"garbage" + good)
    kinds = [type(e) for e in events]
    assert ChecksumError in kinds and BadEndError in kinds and BadLengthError in kinds
    assert kinds[-1] is Frame
    c = finder.counters
    assert c.frames == 1 and c.bad_checksums >= 1 and c.bad_end_bytes >= 1 and c.bad_lengths >= 1
    assert c.garbage_bytes > 0


@given(st.integers(0, 0xFFFF), st.binary(max_size=5000))
def test_absurd_lengths_keep_the_buffer_bounded(length, body):
    finder = FrameFinder(max_length=300)
    finder.feed(bytes((START, length & 0xFF, length >> 8)) + body)
    assert finder.pending <= finder.max_frame_size


def test_flush_releases_frames_held_behind_a_false_start_at_the_end_of_a_burst():
    good = encode_frame(0, b"")
    finder = FrameFinder()
    assert finder.feed(b"\x01" + good) == []  # 01 01 02 ... claims LENGTH 513: waits
    events = finder.flush()
    assert isinstance(events[0], FrameError) and [e.raw for e in events if isinstance(e, Frame)] == [good]


def test_truncated_frame_waits_then_completes():
    frame = encode_frame(20, bytes(20))
    finder = FrameFinder()
    assert finder.feed(frame[:-1]) == []
    assert finder.pending == len(frame) - 1
    assert [e.raw for e in finder.feed(frame[-1:])] == [frame]
    assert finder.reset() == 0


def test_one_percent_corruption_recovers_almost_every_intact_frame():
    rng = random.Random(7)
    originals = [encode_frame(7, bytes(rng.randrange(256) for _ in range(42))) for _ in range(3000)]
    stream = bytearray(b"".join(originals))
    corrupted_frames, offset = set(), 0
    for index, frame in enumerate(originals):
        for k in range(len(frame)):
            if rng.random() < 0.01:
                stream[offset + k] = rng.randrange(256)
                corrupted_frames.add(index)
        offset += len(frame)
    intact = [f for i, f in enumerate(originals) if i not in corrupted_frames]
    finder = FrameFinder()
    found = set()
    pos = 0
    while pos < len(stream):
        step = rng.randrange(1, 200)
        found.update(e.raw for e in finder.feed(bytes(stream[pos : pos + step])) if isinstance(e, Frame))
        pos += step
    recovered = sum(1 for f in intact if f in found)
    assert recovered / len(intact) >= 0.999
    assert all(decode_frame(f) for f in found)


def test_decode_frame_rejects_each_fault_with_its_own_type():
    good = encode_frame(7, b"")
    with pytest.raises(FrameError):
        decode_frame(b"\x02" + good[1:])
    with pytest.raises(ChecksumError):
        decode_frame(good[:-2] + bytes((good[-2] ^ 1,)) + good[-1:])
    with pytest.raises(BadLengthError):
        decode_frame(good + b"\x00")


@pytest.mark.parametrize("length", [252, 253, 257, 258, 259, 300, 4092])
def test_heaviest_frames_either_side_of_the_adler_bound_are_found_and_a_flipped_sum_rejected(length):
    # A payload of 0xFF bytes makes the largest byte sum a frame of this LENGTH can carry; from
    # LENGTH 258 on it passes Adler-32's modulus, and the finder must sum the plain way.
    frame = encode_frame(0xFF, b"\xff" * (length - 2))
    assert [e.raw for e in FrameFinder().feed(frame)] == [frame]
    flipped = bytearray(frame)
    flipped[-2] ^= 0x01
    events = FrameFinder().feed(bytes(flipped))
    assert not any(isinstance(e, Frame) for e in events)
    assert any(isinstance(e, ChecksumError) and e.raw == bytes(flipped) for e in events)


def test_a_frame_error_keeps_its_message_and_its_bytes():
    error = ChecksumError("checksum mismatch", bytearray(b"\x01\x02"))
    assert str(error) == "checksum mismatch" and error.raw == b"\x01\x02"
    assert FrameError("no bytes").raw == b""
