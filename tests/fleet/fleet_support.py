"""Emulated robots of the fleet tests, each a FleetNode in its own process
(``robot_process.py``) with its own state directory, and a workstation they connect to."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

from scoutd.fleet.config import FleetSettings
from scoutd.fleet.workstation import FleetClient

REPO = Path(__file__).resolve().parents[2]
ROBOT_PROCESS = Path(__file__).with_name("robot_process.py")
#: Long enough for a loaded two-core machine to start a Python process with numpy and Zenoh.
JOIN_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class RobotProcess:
    """One emulated robot: its own process, Zenoh session and state directory."""

    def __init__(self, settings: FleetSettings, state_dir: Path) -> None:
        self.settings = settings
        self.robot = settings.robot_id
        self.state_dir = state_dir
        self.process: subprocess.Popen | None = None

    def start(self) -> RobotProcess:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.process = subprocess.Popen(
            [sys.executable, str(ROBOT_PROCESS), json.dumps(asdict(self.settings)), str(self.state_dir)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO,
        )
        return self

    def wait_ready(self) -> None:
        line = self.process.stdout.readline()
        assert json.loads(line) == {"ready": self.robot}, line

    def ask(self, op: str, **fields) -> dict:
        self.process.stdin.write(json.dumps({"op": op, **fields}) + "\n")
        self.process.stdin.flush()
        return json.loads(self.process.stdout.readline())

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            try:
                self.ask("quit")
                self.process.wait(timeout=10)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                self.process.kill()
                self.process.wait()
        self.process = None


def seed_state_dir(state_dir: Path, robot: str, artefacts) -> list[str]:
    """Two finished recordings (the first with its sidecar) in demos/; returns their names."""
    demo, sidecar, _ = artefacts
    (state_dir / "demos").mkdir(parents=True)
    names = [f"{robot}-session-1.mcap", f"{robot}-session-2.mcap"]
    for name in names:
        shutil.copyfile(demo, state_dir / "demos" / name)
    shutil.copyfile(sidecar, state_dir / "demos" / (names[0] + ".selection.json"))
    return names


def wait_for(predicate, timeout_s: float = JOIN_TIMEOUT_S, step_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(step_s)


class Fleet:
    """Three robots connected to a workstation that listens on one port (or, with
    ``workstation_connects``, listening robots the workstation connects to)."""

    def __init__(
        self, tmp_path: Path, artefacts, *, robots: int = 3, workstation_connects: bool = False, **auth
    ) -> None:
        self.tmp_path = tmp_path
        self.workstation_port = free_port()
        self.auth = auth
        self.workstation_connects = workstation_connects
        self.robots: list[RobotProcess] = []
        self.recordings: dict[str, list[str]] = {}
        for n in range(1, robots + 1):
            robot = f"scout-{n}"
            state_dir = tmp_path / robot
            self.recordings[robot] = seed_state_dir(state_dir, robot, artefacts)
            settings = FleetSettings(
                robot,
                listen=(self.endpoint(free_port()),),
                connect=() if workstation_connects else (self.endpoint(self.workstation_port),),
                **self.robot_auth(robot),
            )
            self.robots.append(RobotProcess(settings, state_dir).start())
        for robot in self.robots:
            robot.wait_ready()
        self.client: FleetClient | None = None

    def endpoint(self, port: int) -> str:
        return f"{'tls' if self.auth.get('common', {}).get('tls_root_ca') else 'tcp'}/127.0.0.1:{port}"

    def workstation_endpoints(self) -> dict:
        """Where a workstation (or another client) of this fleet listens or connects."""
        if self.workstation_connects:
            return {"connect": tuple(robot.settings.listen[0] for robot in self.robots)}
        return {"listen": (self.endpoint(self.workstation_port),)}

    def robot_auth(self, robot: str) -> dict:
        return dict(self.auth.get("robots", {}).get(robot, self.auth.get("common", {})))

    def workstation(self, **extra) -> FleetClient:
        settings = FleetSettings(
            "workstation",
            **self.workstation_endpoints(),
            **self.auth.get("workstation", self.auth.get("common", {})),
        )
        self.client = FleetClient(settings, **extra)
        assert wait_for(lambda: len([r for r in self.client.status() if not r.stale]) == len(self.robots)), (
            "the robots did not join the workstation"
        )
        return self.client

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        for robot in self.robots:
            robot.stop()
