"""kill -9 during recording (reliability row 10): nothing acknowledged is lost.

A worker process records steps at about 100 Hz and acknowledges each one on stdout after
``write_step`` returned; the test kills it with SIGKILL at random moments, recovers the file,
and checks the steps against the acknowledgements it saw. The promise checked is the
recorder's own (every record is handed to the OS before ``write_step`` returns, so every
acknowledged step survives), which contains the one reliability.md asks for (every step
acknowledged longer ago than the fsync interval is readable).
"""

from __future__ import annotations

import os
import random
import selectors
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scoutd.runtime.recording import open_recording

WORKER = Path(__file__).with_name("_record_worker.py")
KILLS = 24
FSYNC_INTERVAL_S = 1.0  # the worker's Recorder default
STEPS_PER_EPISODE = 50
START_TIMEOUT_S = 20.0


def run_until_killed(path: Path, run_s: float) -> tuple[list[tuple[int, float]], float]:
    """Start a worker, kill it ``run_s`` after its first acknowledgement.

    Returns (acknowledged index, time the parent saw it) pairs and the time of the kill.
    """
    worker = subprocess.Popen(
        [sys.executable, str(WORKER), str(path), str(STEPS_PER_EPISODE), "100"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    acks: list[tuple[int, float]] = []
    pending = b""

    def take(chunk: bytes, seen_s: float) -> None:
        nonlocal pending
        *lines, pending = (pending + chunk).split(b"\n")
        acks.extend((int(line), seen_s) for line in lines)

    selector = selectors.DefaultSelector()
    selector.register(worker.stdout, selectors.EVENT_READ)
    fd = worker.stdout.fileno()
    started_s = time.monotonic()
    kill_at_s = None
    try:
        while True:
            now_s = time.monotonic()
            if kill_at_s is not None and now_s >= kill_at_s:
                break
            if kill_at_s is None and now_s - started_s > START_TIMEOUT_S:
                pytest.fail(
                    "the recording worker acknowledged nothing; stderr: "
                    + worker.stderr.read1().decode(errors="replace")
                )
            wait_s = (kill_at_s if kill_at_s is not None else started_s + START_TIMEOUT_S) - now_s
            if not selector.select(max(0.0, wait_s)):
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                worker.wait()
                pytest.fail("the recording worker died by itself: " + worker.stderr.read().decode(errors="replace"))
            take(chunk, time.monotonic())
            if kill_at_s is None and acks:
                kill_at_s = acks[0][1] + run_s
        os.kill(worker.pid, signal.SIGKILL)
        killed_s = time.monotonic()
        worker.wait()
        # Lines already in the pipe were written, hence acknowledged, before the kill.
        while chunk := os.read(fd, 65536):
            take(chunk, killed_s)
    finally:
        selector.close()
        if worker.poll() is None:
            worker.kill()
            worker.wait()
        worker.stdout.close()
        worker.stderr.close()
    assert worker.returncode == -signal.SIGKILL
    return acks, killed_s


def test_kill_9_at_random_moments_loses_no_acknowledged_step(tmp_path):
    rng = random.Random(2024)
    # Mostly short runs to keep the test quick, some past the fsync interval and several
    # episode ends so that both the synced and the unsynced tail are exercised.
    run_times_s = [rng.uniform(0.02, 0.6) for _ in range(KILLS - 6)]
    run_times_s += [rng.uniform(FSYNC_INTERVAL_S, 1.6 * FSYNC_INTERVAL_S) for _ in range(6)]
    rng.shuffle(run_times_s)
    old_steps_checked = 0
    for kill, run_s in enumerate(run_times_s):
        path = tmp_path / f"kill{kill}.mcap"
        acks, killed_s = run_until_killed(path, run_s)
        assert [index for index, _ in acks] == list(range(len(acks)))

        recording = open_recording(path, recover=True)
        assert recording.torn and not recording.live, f"kill {kill}"
        assert recording.recovered_path.exists() and path.exists()
        readable = [
            step["controller_time_ms"] // 10 for episode in recording.episodes.values() for step in episode.steps
        ]
        assert readable == list(range(len(readable))), f"kill {kill}: gap or disorder"

        old = [index for index, seen_s in acks if killed_s - seen_s > FSYNC_INTERVAL_S]
        old_steps_checked += len(old)
        assert all(index < len(readable) for index in old), (
            f"kill {kill} after {run_s:.2f} s: a step acknowledged more than "
            f"{FSYNC_INTERVAL_S} s before the kill is missing"
        )
        # At most the one step in flight beyond the acknowledgements, never one short.
        assert len(acks) <= len(readable) <= len(acks) + 1, (
            f"kill {kill} after {run_s:.2f} s: {len(acks)} acknowledged, {len(readable)} readable"
        )
        finished = [e for e in recording.episodes.values() if e.status == "complete"]
        assert all(len(e.steps) == STEPS_PER_EPISODE for e in finished)
    assert old_steps_checked > 0
