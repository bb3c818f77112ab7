"""Issue 14's "done when": ``scoutctl run MODEL --sim --live`` in its own process, watched by a
Foxglove client: the channels are advertised with their schemas, and the sonar ring, the path,
the monitor and the log arrive while the model drives."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from foxglove_client import FoxgloveClient, fields, packed_doubles

from scoutd.live.channels import CHANNELS

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def connect(url: str, process: subprocess.Popen, wait_s: float = 30.0) -> FoxgloveClient:
    """The viewer, once the run's view listens (it starts after the robot is opened)."""
    deadline = time.monotonic() + wait_s
    while True:
        try:
            return FoxgloveClient(url)
        except OSError:
            assert process.poll() is None, process.communicate()[1]
            assert time.monotonic() < deadline, f"nothing listens on {url}"
            time.sleep(0.1)


def test_a_simulated_run_is_watched_live_in_foxglove(wall_model, tmp_path):
    port = free_port()
    env = dict(os.environ, PYTHONPATH=str(REPO), XDG_DATA_HOME=str(tmp_path / "xdg"))
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "scoutd.cli",
            "run",
            str(wall_model),
            "--sim",
            "--duration",
            "8",
            "--json",
            "--requests",
            str(tmp_path / "requests.jsonl"),
            "--live",
            f"127.0.0.1:{port}",
        ],
        env=env,
        cwd=str(REPO),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        viewer = connect(f"ws://127.0.0.1:{port}", process)
        viewer.wait_for_channels(CHANNELS)
        for topic, spec in CHANNELS.items():
            channel = viewer.channels[topic]
            assert (channel["schemaName"], channel["encoding"]) == (spec.schema_name, spec.message_encoding), topic
        viewer.subscribe("/sonar/scan", "/odom/path", "/monitor", "/tf", "/sim/world")
        seen: dict[str, list[bytes]] = {}
        for topic, _, payload in viewer.messages(timeout_s=20):
            seen.setdefault(topic, []).append(payload)
            if len(seen.get("/monitor", [])) >= 3 and len(seen.get("/odom/path", [])) >= 5:
                break
        viewer.close()
        out, err = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    assert f"live view on ws://127.0.0.1:{port}" in err
    assert json.loads(out)["model"] == str(wall_model)
    ranges = packed_doubles(fields(seen["/sonar/scan"][-1])[6][0])
    assert len(ranges) == 16 and any(math.isfinite(r) for r in ranges)  # the ring sees the wall
    trails = [len(fields(p).get(3, [])) for p in seen["/odom/path"]]
    assert trails[-1] > trails[0]  # the path grows as the model drives
    monitor = [json.loads(p) for p in seen["/monitor"]]
    assert all(isinstance(m["distance"], float) and m["threshold"] > 0 and m["alert"] in (0, 1) for m in monitor)
    assert len(monitor[-1]["characteristic_vector"]) > 0
    assert any(b"base_link_true" in p for p in seen["/tf"])  # the true pose, in simulation
    assert seen["/sim/world"]
