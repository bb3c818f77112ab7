"""How close the driver gets to the serial wire's limit, and what each cycle costs the host.

Runs the emulator in a separate process on a pty (replies paced at the baud rate, so its CPU
is not counted here), opens it with ``drivers.scout.ScoutDriver`` and sends VM commands back
to back for a while; every VM is answered with a full state package, so one cycle is one
command and one fresh state, as in the control loop.

Figures (printed and written to bench/results/link_rate.json):

* ``wire_limit_hz``: 1 / (bytes per exchange x 10 bits / baud), the bytes per exchange counted
  by the driver in this run (12 + 48 for VM at 8N1: about 64 Hz at 38400);
* ``cycles_per_s`` and ``fraction_of_wire_limit`` (target >= 0.95);
* ``cpu_ms_per_cycle``: ``time.process_time`` of this process (only the driver runs here)
  per cycle (target <= 0.25 ms);
* a baseline measured in the same run against the same emulator: the barest possible host
  (``os.write`` the frame, ``os.read`` until 48 bytes, nothing decoded or checked). On a busy
  machine the emulator's own scheduling sets the ceiling; ``fraction_of_bare_host`` says how
  much of what this machine allows right now the driver gets;
* ``cpu_stages``: a profile pass (on CPU time) of the driver's cycle, grouped by stage:
  encoding, the frame finder, decoding, transport system calls, transaction bookkeeping.

The pty emulator paces only its replies (a pty delivers the host's bytes at once), so the
reply-only limit is reported as well: a fraction above 1 against the full-exchange limit means
the request's 12 bytes cost no line time here, as they would on a real serial port.

Usage: .venv/bin/python bench/link_rate.py [--seconds 5] [--baud 38400]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from drivers.link import BITS_PER_BYTE  # noqa: E402  (bench scripts run from a checkout)
from drivers.scout import ScoutDriver  # noqa: E402  (bench scripts run from a checkout)

RESULTS = ROOT / "bench" / "results" / "link_rate.json"
TARGET_FRACTION = 0.95
TARGET_CPU_MS = 0.25
#: Stages of a cycle for the CPU breakdown, by the file a profiled function lives in.
STAGES = (
    ("frame finder", "firmware_proto/framing.py"),
    ("encode/decode", "firmware_proto/"),
    ("transport (link, pyserial, syscalls)", "drivers/link.py"),
    ("transport (link, pyserial, syscalls)", "serial/"),
    ("transaction (drivers/scout.py)", "drivers/scout.py"),
)


def start_emulator(link_path: Path, baud: int) -> subprocess.Popen:
    emulator = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sim_backend.pty_server",
            "--link",
            str(link_path),
            "--baud",
            str(baud),
            "--world",
            "straight-wall",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    deadline = time.monotonic() + 20.0
    while not link_path.exists():
        if emulator.poll() is not None:
            raise SystemExit(f"the emulator exited early:\n{emulator.stdout.read()}")
        if time.monotonic() > deadline:
            emulator.terminate()
            raise SystemExit(f"the emulator did not publish {link_path} within 20 s")
        time.sleep(0.02)
    return emulator


def latency_breakdown(driver: ScoutDriver, cycles: int) -> dict:
    """Where a cycle's time goes, from raw-byte tap timestamps (a separate pass: the tap itself
    costs CPU that the main figures must not include)."""
    events: list[tuple[str, float]] = []

    def tap(direction: str, data: bytes, t: float) -> None:
        events.append((direction, t))

    driver.add_tap(tap)
    for _ in range(cycles):
        driver.drive_wheels(0, 0)
    driver.remove_tap(tap)
    first_rx, last_rx, host_gap = [], [], []
    tx_t = prev_last_rx = None
    for direction, t in events:
        if direction == "tx":
            if prev_last_rx is not None:
                host_gap.append(t - prev_last_rx)
            tx_t, prev_last_rx = t, None
        else:
            if prev_last_rx is None:
                first_rx.append(t - tx_t)
            prev_last_rx = t
            last_rx.append((tx_t, t))
    replies = {}
    for tx, t in last_rx:
        replies[tx] = t
    reply_total = sorted(t - tx for tx, t in replies.items())

    def median(xs: list[float]) -> float:
        return sorted(xs)[len(xs) // 2] * 1000.0

    return {
        "median_ms_send_to_first_reply_byte": round(median(first_rx), 3),
        "median_ms_send_to_last_reply_byte": round(median(reply_total), 3),
        "median_ms_host_gap_reply_to_next_send": round(median(host_gap), 3),
    }


def bare_host_rate(url: str, seconds: float) -> dict:
    """The same VM exchange with nothing but system calls: the ceiling on this machine now."""
    import os
    import select

    from firmware_proto.messages import VM

    frames = (VM(0, 0).to_bytes(), VM(10, 10).to_bytes())
    fd = os.open(url, os.O_RDWR | os.O_NOCTTY)
    try:
        import tty

        tty.setraw(fd)
        cycles = 0
        cpu_start, wall_start = time.process_time(), time.monotonic()
        while time.monotonic() - wall_start < seconds:
            os.write(fd, frames[cycles & 1])
            got = 0
            while got < 48:
                if not select.select([fd], [], [], 1.0)[0]:
                    raise SystemExit("the emulator stopped answering the bare host")
                got += len(os.read(fd, 4096))
            cycles += 1
        wall_s, cpu_s = time.monotonic() - wall_start, time.process_time() - cpu_start
    finally:
        os.close(fd)
    return {
        "bare_host_cycles_per_s": round(cycles / wall_s, 2),
        "bare_host_cpu_ms_per_cycle": round(1000.0 * cpu_s / cycles, 4),
    }


def cpu_stages(driver: ScoutDriver, cycles: int) -> dict:
    """CPU per cycle by stage, from a profile on CPU time (a separate pass: profiling slows the
    cycle, so only the shares mean anything, scaled here to the measured CPU per cycle)."""
    import cProfile
    import pstats

    profile = cProfile.Profile(time.process_time)
    profile.enable()
    for i in range(cycles):
        driver.drive_wheels(i & 1, i & 1)
    profile.disable()
    totals: dict[str, float] = {}
    for (filename, _line, _name), (_cc, _nc, tottime, _ct, _callers) in pstats.Stats(profile).stats.items():
        stage = next((name for name, part in STAGES if part in filename), None)
        if stage is None:
            stage = "transport (link, pyserial, syscalls)" if filename == "~" else "other"
        totals[stage] = totals.get(stage, 0.0) + tottime
    whole = sum(totals.values()) or 1.0
    return {stage: round(share / whole, 3) for stage, share in sorted(totals.items(), key=lambda kv: -kv[1])}


def measure(url: str, seconds: float, baud: int) -> dict:
    with ScoutDriver.open(url, baud=baud) as driver:
        for _ in range(20):  # warm up: first-call costs are not what a control loop pays
            driver.drive_wheels(0, 0)
        before = driver.counters
        speeds = (0, 10)
        cycles = 0
        cpu_start = time.process_time()
        wall_start = time.monotonic()
        while time.monotonic() - wall_start < seconds:
            speed = speeds[cycles & 1]
            driver.drive_wheels(speed, speed)
            cycles += 1
        wall_s = time.monotonic() - wall_start
        cpu_s = time.process_time() - cpu_start
        after = driver.counters
        breakdown = latency_breakdown(driver, cycles=100)
        stages = cpu_stages(driver, cycles=200)
        driver.stop()

    bytes_out = (after.bytes_out - before.bytes_out) / cycles
    bytes_in = (after.bytes_in - before.bytes_in) / cycles
    byte_s = BITS_PER_BYTE / baud
    wire_limit_hz = 1.0 / ((bytes_out + bytes_in) * byte_s)
    reply_limit_hz = 1.0 / (bytes_in * byte_s)
    rate = cycles / wall_s
    return {
        "baud": baud,
        "seconds": round(wall_s, 3),
        "cycles": cycles,
        "bytes_out_per_cycle": bytes_out,
        "bytes_in_per_cycle": bytes_in,
        "wire_limit_hz": round(wire_limit_hz, 2),
        "reply_only_limit_hz": round(reply_limit_hz, 2),
        "cycles_per_s": round(rate, 2),
        "fraction_of_wire_limit": round(rate / wire_limit_hz, 3),
        "fraction_of_reply_only_limit": round(rate / reply_limit_hz, 3),
        "cpu_ms_per_cycle": round(1000.0 * cpu_s / cycles, 4),
        "target_fraction": TARGET_FRACTION,
        "target_cpu_ms_per_cycle": TARGET_CPU_MS,
        **breakdown,
        "cpu_stage_shares": stages,
        "timeouts": after.timeouts - before.timeouts,
        "bad_frames": after.bad_frames - before.bad_frames,
        "stale_bytes_drained": after.stale_bytes_drained - before.stale_bytes_drained,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], epilog="example: .venv/bin/python bench/link_rate.py --seconds 5"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="measuring time (default %(default)s)")
    parser.add_argument("--baud", type=int, default=38400, help="line speed (default %(default)s)")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="link-rate-") as tmp:
        link_path = Path(tmp) / "scout"
        emulator = start_emulator(link_path, args.baud)
        try:
            result = measure(str(link_path), args.seconds, args.baud)
            result.update(bare_host_rate(str(link_path), args.seconds))
        finally:
            emulator.terminate()
            emulator.wait(timeout=10)

    result["fraction_of_bare_host"] = round(result["cycles_per_s"] / result["bare_host_cycles_per_s"], 3)
    result["meets_rate_target"] = result["fraction_of_wire_limit"] >= TARGET_FRACTION
    result["meets_cpu_target"] = result["cpu_ms_per_cycle"] <= TARGET_CPU_MS
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"VM+state cycles: {result['cycles_per_s']:.1f}/s over {result['seconds']} s at {args.baud} baud")
    print(
        f"wire limit ({result['bytes_out_per_cycle']:.0f} + {result['bytes_in_per_cycle']:.0f} bytes): "
        f"{result['wire_limit_hz']:.1f} Hz -> fraction {result['fraction_of_wire_limit']:.3f} "
        f"(target >= {TARGET_FRACTION}); reply-only limit {result['reply_only_limit_hz']:.1f} Hz -> "
        f"{result['fraction_of_reply_only_limit']:.3f}"
    )
    print(f"host CPU per cycle: {result['cpu_ms_per_cycle']:.3f} ms (target <= {TARGET_CPU_MS} ms)")
    print(
        f"median per cycle: send -> first reply byte {result['median_ms_send_to_first_reply_byte']:.2f} ms, "
        f"-> last reply byte {result['median_ms_send_to_last_reply_byte']:.2f} ms, "
        f"last reply byte -> next send {result['median_ms_host_gap_reply_to_next_send']:.3f} ms"
    )
    print(
        f"baseline, same run: a bare host (syscalls only) gets {result['bare_host_cycles_per_s']:.1f}/s at "
        f"{result['bare_host_cpu_ms_per_cycle']:.3f} ms CPU -> the driver reaches "
        f"{result['fraction_of_bare_host']:.3f} of what this machine allows now"
    )
    print(
        "CPU per cycle by stage: "
        + ", ".join(
            f"{stage} {share:.0%} ({share * result['cpu_ms_per_cycle']:.3f} ms)"
            for stage, share in result["cpu_stage_shares"].items()
        )
    )
    print(f"timeouts {result['timeouts']}, bad frames {result['bad_frames']}; wrote {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
