"""Frame finder throughput on a long mixed stream with 1 % corrupted bytes.

Prints MB/s, the ratio to the target (20 MB/s) and to the 38400-baud wire (3840 B/s), and the
fraction of intact frames recovered. Writes bench/results/frame_finder.json. The figure is the
best of three runs on the process's CPU time; the wall-clock one is printed beside it, since on
a shared machine the wall clock also counts the time other programs held the CPU.

The timed runs use each feed's list and let it go, as the driver does. A last run keeps every
one of the ~210,000 frames and errors alive to count the recovered frames; its rate is printed
too, since the garbage collector then walks all of them (a cost of keeping, not of finding).

    .venv/bin/python bench/frame_finder.py
"""

from __future__ import annotations

import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from firmware_proto.framing import Frame, FrameFinder, encode_frame  # noqa: E402  (bench scripts run from a checkout)
from firmware_proto.messages import STATE_REPLY_TYPES  # noqa: E402  (bench scripts run from a checkout)

TARGET_MB_S = 20.0
WIRE_BYTES_PER_S = 38400 / 10


def build_stream(n_frames: int, corruption: float, seed: int = 1):
    rng = random.Random(seed)
    types = sorted(STATE_REPLY_TYPES)
    frames, stream, corrupted = [], bytearray(), set()
    for i in range(n_frames):
        kind = rng.random()
        if kind < 0.8:
            frame = encode_frame(rng.choice(types), bytes(rng.randrange(256) for _ in range(42)))
        elif kind < 0.95:
            frame = encode_frame(rng.randrange(256), bytes(rng.randrange(256) for _ in range(rng.randrange(17))))
        else:
            frame = encode_frame(20, bytes(rng.randrange(256) for _ in range(20)))
        start = len(stream)
        stream += frame
        if rng.random() < 0.05:
            stream += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
        for k in range(start, start + len(frame)):
            if rng.random() < corruption:
                stream[k] = rng.randrange(256)
                corrupted.add(i)
        frames.append(frame)
    return bytes(stream), frames, corrupted


def feed_all(finder: FrameFinder, stream: bytes, chunk: int, keep: list | None) -> None:
    for pos in range(0, len(stream), chunk):
        events = finder.feed(stream[pos : pos + chunk])
        if keep is not None:
            keep += events
    events = finder.flush()
    if keep is not None:
        keep += events


def main() -> int:
    stream, frames, corrupted = build_stream(200_000, 0.01)
    chunk = 4096
    best = best_wall = float("inf")
    for _ in range(3):
        finder = FrameFinder()
        t0, c0 = time.perf_counter(), time.process_time()
        feed_all(finder, stream, chunk, None)
        best = min(best, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - t0)
    got: list = []
    finder = FrameFinder()
    c0 = time.process_time()
    feed_all(finder, stream, chunk, got)
    keeping = time.process_time() - c0
    found = {e.raw for e in got if isinstance(e, Frame)}
    intact = [f for i, f in enumerate(frames) if i not in corrupted]
    recovered = sum(1 for f in intact if f in found) / len(intact)
    mb_s = len(stream) / best / 1e6
    figures = {
        "stream_bytes": len(stream),
        "frames": len(frames),
        "byte_corruption": 0.01,
        "cpu_seconds": round(best, 4),
        "mb_per_s": round(mb_s, 2),
        "wall_seconds": round(best_wall, 4),
        "mb_per_s_wall": round(len(stream) / best_wall / 1e6, 2),
        "mb_per_s_keeping_every_result": round(len(stream) / keeping / 1e6, 2),
        "ratio_to_target_20mb_s": round(mb_s / TARGET_MB_S, 3),
        "ratio_to_wire_38400": round(len(stream) / best / WIRE_BYTES_PER_S, 1),
        "intact_frames_recovered": round(recovered, 6),
        "max_buffer_bytes": finder.max_frame_size,
    }
    path = write_result("frame_finder", figures)
    print(
        f"frame finder: {mb_s:.1f} MB/s of CPU time ({figures['mb_per_s_wall']:.1f} MB/s wall) = "
        f"{mb_s / TARGET_MB_S:.2f} x target (20 MB/s), "
        f"{figures['ratio_to_wire_38400']:.0f} x the 38400-baud wire; "
        f"{figures['mb_per_s_keeping_every_result']:.1f} MB/s keeping every result; "
        f"intact frames recovered {recovered:.4%} -> {path}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
