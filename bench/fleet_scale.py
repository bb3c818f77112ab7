"""The fleet at 5, 10 and 20 emulated robots on loopback: alert latency, status latency, pull
throughput, and CPU per robot on the workstation and per tick on a robot.

Owns: the figures for issue 15's scale goals (p99 alert-to-workstation latency under 100 ms at
20 robots; pull within 50 % of a plain local copy; per-robot cost not growing with the fleet).
Each robot is its own process with its own Zenoh session (this script run with ``--robot``): a
10 Hz loop on absolute deadlines that offers a live snapshot every tick and a monitor alert
stamped with the wall clock every 0.5 s, first with the fleet off, then on, so its CPU per tick
and tick lateness are compared in the same process. The workstation is this process: a
FleetClient that timestamps each alert as it arrives (same machine, same clock), times
``status()``, then pulls every robot's recording and compares with ``shutil.copyfile`` + fsync
of the same files, in alternating pairs (each pull a fresh workstation session), the median
ratio reported. Must never: assert a speed (prints figures and ratios, writes
bench/results/fleet_scale.json).

Run: .venv/bin/python bench/fleet_scale.py [--sizes 5 10 20] [--seconds S] [--file-mb MB] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.fleet.config import FleetSettings  # noqa: E402  (bench scripts run from a checkout)
from scoutd.fleet.robot import FleetNode  # noqa: E402  (bench scripts run from a checkout)
from scoutd.fleet.workstation import FleetClient  # noqa: E402  (bench scripts run from a checkout)

TICK_S = 0.1
ALERT_EVERY_TICKS = 5


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    if not ordered:
        return float("nan")
    return ordered[min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))]


# -- one robot (its own process) --------------------------------------------------------------
def ticks(seconds: float, node: FleetNode | None) -> dict:
    """A 10 Hz loop on absolute deadlines; with a node, offers what the runtime would."""
    n = int(seconds / TICK_S)
    late_ms = []
    cpu0 = time.process_time()
    start = time.monotonic()
    for k in range(n):
        deadline = start + k * TICK_S
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late_ms.append((time.monotonic() - deadline) * 1e3)
        snapshot = {"tick": k, "sonar_in": [40] * 16, "pose": [0.0, 0.0, 0.0], "battery_v": 12.6}
        if node is not None:
            node.offer_live(snapshot)
            if k % ALERT_EVERY_TICKS == 0:
                node.offer_event("monitor-alert", {"sent_unix_ns": time.time_ns(), "tick": k})
    cpu_s = time.process_time() - cpu0  # every thread of the process: the fleet's too
    return {"ticks": n, "cpu_ms_per_tick": cpu_s / n * 1e3, "late_p99_ms": percentile(late_ms, 99)}


def robot_main(settings_json: str, state_dir: str) -> None:
    settings = FleetSettings(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(settings_json).items()}
    )
    status = {"mode": "run", "safety": "ok", "battery_v": 12.6, "loop": {"late_ticks": 0}, "model_path": None}
    node = FleetNode(settings, state_dir, lambda: status).start()
    print(json.dumps({"ready": settings.robot_id}), flush=True)
    for line in sys.stdin:
        command = json.loads(line)
        if command["op"] == "ticks":
            off = ticks(command["seconds"], None)
            on = ticks(command["seconds"], node)
            print(json.dumps({"off": off, "on": on, "dropped": node.dropped}), flush=True)
        elif command["op"] == "quit":
            node.close()
            print("{}", flush=True)
            return


# -- the workstation ------------------------------------------------------------------------
def run_size(size: int, seconds: float, file_mb: float, repeats: int, workdir: Path) -> dict:
    ws_port = free_port()
    ws_endpoint = f"tcp/127.0.0.1:{ws_port}"
    robots = []
    data = os.urandom(int(file_mb * 1e6))
    for n in range(size):
        robot = f"scout-{n + 1}"
        state = workdir / f"n{size}" / robot
        (state / "demos").mkdir(parents=True)
        (state / "demos" / f"{robot}-session.mcap").write_bytes(data)
        settings = FleetSettings(robot, connect=(ws_endpoint,))
        process = subprocess.Popen(
            [sys.executable, __file__, "--robot", json.dumps(asdict(settings)), str(state)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        robots.append((robot, state, process))
    for robot, _, process in robots:
        assert json.loads(process.stdout.readline()) == {"ready": robot}
    client = FleetClient(FleetSettings("workstation", listen=(ws_endpoint,)))
    try:
        wait_for_fleet(client, size)
        latencies_ms: list[float] = []
        lock = threading.Lock()

        def on_event(robot: str, event: dict) -> None:
            sent = event.get("detail", {}).get("sent_unix_ns")
            if sent is not None:
                with lock:
                    latencies_ms.append((time.time_ns() - sent) / 1e6)

        client.watch(on_event)
        for _, _, process in robots:
            process.stdin.write(json.dumps({"op": "ticks", "seconds": seconds}) + "\n")
            process.stdin.flush()
        time.sleep(seconds)  # the robots' fleet-off half: nothing arrives
        cpu0 = time.process_time()
        robot_figures = [json.loads(process.stdout.readline()) for _, _, process in robots]
        ws_cpu_s = time.process_time() - cpu0
        status_ms = []
        for _ in range(20):
            t0 = time.perf_counter()
            rows = client.status()
            status_ms.append((time.perf_counter() - t0) * 1e3)
        assert len(rows) == size

        pulls = []
        for repeat in range(repeats):
            if repeat:
                # Each pull is a fresh workstation session, as `scoutctl fleet pull` is; the
                # robots stay up (a robot daemon serves many pulls), so only the first pull
                # meets robots that never served a file.
                client.close()
                client = FleetClient(FleetSettings("workstation", listen=(ws_endpoint,)))
                wait_for_fleet(client, size)
            pulls.append(pull_against_copy(client, robots, workdir / f"n{size}-r{repeat}"))
    finally:
        client.close()
        for _, _, process in robots:
            try:
                process.stdin.write('{"op": "quit"}\n')
                process.stdin.flush()
                process.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                process.kill()
    on = [f["on"] for f in robot_figures]
    off = [f["off"] for f in robot_figures]
    alerts_expected = size * int(seconds / TICK_S / ALERT_EVERY_TICKS)
    return {
        "robots": size,
        "alerts_expected": alerts_expected,
        "alerts_received": len(latencies_ms),
        "alert_latency_ms": {"p50": percentile(latencies_ms, 50), "p99": percentile(latencies_ms, 99)},
        "status_latency_ms": {"p50": percentile(status_ms, 50), "p99": percentile(status_ms, 99)},
        "pull": {
            "mb": pulls[0]["mb"],
            "failed": sum(p["failed"] for p in pulls),
            "repeats": pulls,
            # Median over the repeats: one pull of a few MB moves with whatever else the
            # machine does; the first (cold robots) is kept apart to show the warm-up.
            "mb_per_s": statistics.median(p["mb_per_s"] for p in pulls),
            "local_copy_mb_per_s": statistics.median(p["local_copy_mb_per_s"] for p in pulls),
            "ratio_to_local_copy": statistics.median(p["ratio_to_local_copy"] for p in pulls),
            "first_pull_ratio_to_local_copy": pulls[0]["ratio_to_local_copy"],
        },
        "workstation_cpu_ms_per_robot_per_s": ws_cpu_s / size / seconds * 1e3,
        "robot_cpu_ms_per_tick": {
            "fleet_off": sum(f["cpu_ms_per_tick"] for f in off) / size,
            "fleet_on": sum(f["cpu_ms_per_tick"] for f in on) / size,
        },
        "robot_fleet_cpu_ms_per_tick": sum(
            a["cpu_ms_per_tick"] - b["cpu_ms_per_tick"] for a, b in zip(on, off, strict=True)
        )
        / size,
        "robot_tick_late_p99_ms": {
            "fleet_off": max(f["late_p99_ms"] for f in off),
            "fleet_on": max(f["late_p99_ms"] for f in on),
        },
        "robot_drops": sum(f["dropped"] for f in robot_figures),
    }


def wait_for_fleet(client: FleetClient, size: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len([r for r in client.status() if not r.stale]) < size and time.monotonic() < deadline:
        time.sleep(0.1)


def pull_against_copy(client: FleetClient, robots: list, workdir: Path) -> dict:
    """A plain local copy (copyfile + fsync) of every robot's recordings, then a pull of them."""
    copy_dir = workdir / "copy"
    copy_dir.mkdir(parents=True)
    t0 = time.perf_counter()
    for robot, state, _ in robots:
        for source in (state / "demos").iterdir():
            target = copy_dir / f"{robot}-{source.name}"
            shutil.copyfile(source, target)
            with open(target, "rb+") as stream:
                os.fsync(stream.fileno())
    copy_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    report = client.pull(workdir / "pulled")
    pull_s = time.perf_counter() - t0
    mb = report.bytes_fetched / 1e6
    shutil.rmtree(copy_dir)  # the machine is shared: keep at most one copy per size on disk
    shutil.rmtree(workdir / "pulled")
    return {
        "mb": mb,
        "failed": report.failed,
        "mb_per_s": mb / pull_s,
        "local_copy_mb_per_s": mb / copy_s,
        "ratio_to_local_copy": copy_s / pull_s,
    }


def run_network_gone(seconds: float, workdir: Path) -> dict:
    """One robot whose workstation never answers: the loop with the fleet off, then on."""
    state = workdir / "gone"
    state.mkdir()
    settings = FleetSettings("scout-alone", connect=(f"tcp/127.0.0.1:{free_port()}",))  # nobody there
    process = subprocess.Popen(
        [sys.executable, __file__, "--robot", json.dumps(asdict(settings)), str(state)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert json.loads(process.stdout.readline()) == {"ready": "scout-alone"}
        process.stdin.write(json.dumps({"op": "ticks", "seconds": seconds}) + "\n")
        process.stdin.flush()
        figures = json.loads(process.stdout.readline())
        process.stdin.write('{"op": "quit"}\n')
        process.stdin.flush()
        process.wait(timeout=10)
    finally:
        if process.poll() is None:
            process.kill()
    return figures


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--robot":
        robot_main(sys.argv[2], sys.argv[3])
        return 0
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="example: .venv/bin/python bench/fleet_scale.py --sizes 5 10 20"
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=[5, 10, 20])
    parser.add_argument("--seconds", type=float, default=6.0, help="alert phase per fleet size (default %(default)s)")
    parser.add_argument(
        "--repeats", type=int, default=5, help="pulls per fleet size, median reported (default %(default)s)"
    )
    parser.add_argument("--file-mb", type=float, default=4.0, help="recording size per robot (default %(default)s)")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="fleet-scale-") as tmp:
        for size in args.sizes:
            figures = run_size(size, args.seconds, args.file_mb, args.repeats, Path(tmp))
            results.append(figures)
            print(
                f"{size:3d} robots: alert p50 {figures['alert_latency_ms']['p50']:.1f} ms "
                f"p99 {figures['alert_latency_ms']['p99']:.1f} ms ({figures['alerts_received']}/"
                f"{figures['alerts_expected']}); status p50 {figures['status_latency_ms']['p50']:.1f} ms; "
                f"pull {figures['pull']['mb_per_s']:.0f} MB/s = {figures['pull']['ratio_to_local_copy']:.2f} x "
                f"local copy ({figures['pull']['local_copy_mb_per_s']:.0f} MB/s; medians of {args.repeats}, first pull "
                f"{figures['pull']['first_pull_ratio_to_local_copy']:.2f} x); workstation "
                f"{figures['workstation_cpu_ms_per_robot_per_s']:.2f} ms CPU/robot/s; robot fleet "
                f"{figures['robot_fleet_cpu_ms_per_tick']:.3f} ms CPU/tick; tick late p99 off/on "
                f"{figures['robot_tick_late_p99_ms']['fleet_off']:.2f}/"
                f"{figures['robot_tick_late_p99_ms']['fleet_on']:.2f} ms",
                flush=True,
            )
        gone = run_network_gone(args.seconds, Path(tmp))
        print(
            f"network gone: tick late p99 off/on {gone['off']['late_p99_ms']:.2f}/{gone['on']['late_p99_ms']:.2f} ms, "
            f"CPU per tick off/on {gone['off']['cpu_ms_per_tick']:.3f}/{gone['on']['cpu_ms_per_tick']:.3f} ms, "
            f"{gone['dropped']} dropped",
            flush=True,
        )
    path = write_result(
        "fleet_scale",
        {"sizes": results, "network_gone": gone, "goals": {"alert_p99_ms_at_20": 100, "pull_ratio_to_local_copy": 0.5}},
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
