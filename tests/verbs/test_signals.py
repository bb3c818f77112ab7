"""SIGTERM ends an in-process verb as Ctrl-C does (found by a user: `timeout 5 scoutctl demo`
left a torn recording and no word)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from scoutd.runtime.recording import open_recording

REPO = Path(__file__).resolve().parents[2]


def test_sigterm_during_a_demo_closes_the_recording_and_marks_the_cut_episode(tmp_path):
    out = tmp_path / "demos"
    demo = subprocess.Popen(
        [sys.executable, "-m", "scoutd.cli", "--state-dir", str(tmp_path / "state"), "--socket",
         str(tmp_path / "none.sock"), "demo", "--sim", "--realtime", "--episodes", "1", "--episode-time", "30",
         "--reset-time", "0", "--out", str(out)],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not list(out.glob("*.mcap")) and time.monotonic() < deadline and demo.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)  # some steps recorded
    demo.send_signal(signal.SIGTERM)
    _, err = demo.communicate(timeout=60)
    assert demo.returncode == 143, err
    assert "interrupted; the robot was stopped and" in err and "is marked interrupted" in err and "Traceback" not in err
    [path] = out.glob("*.mcap")
    recording = open_recording(path)
    assert not recording.torn
    [episode] = recording.episodes.values()
    assert episode.status == "interrupted" and episode.steps
