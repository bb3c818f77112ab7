"""Soak (reliability rows 22 and 23): simulated hours of recording with line noise and unplugs.

Owns: running the daemon's stack (the real ``ScoutDriver``, ``ControlLoop`` with its safety
layer, ``DemoSession`` with the ``Recorder``) against the emulated Scout for one simulated
hour, and reporting resident-memory growth, thread counts and whether every acknowledged
step is in the recording. Must never: assert (it prints figures and writes
bench/results/soak.json), or touch anything but a temporary directory.

How the hour is simulated: the emulator runs on virtual time (``scoutsim://?virtual=1``), so
the loop's clock is the simulation's and an hour of 10 Hz ticks runs as fast as the CPU allows.
Everything else is the real code: the driver's transactions, frame finder, reconnect; the
loop's stale/link-down handling; the recorder's writes and fsyncs (paced by the simulated
clock, so one fsync per simulated second). Faults:

* corrupted bytes: each byte crossing the emulated cable (both ways) is replaced by another
  value with probability ``--corrupt``, by wrapping the emulated port's ``read`` and ``write``,
  since a virtual-time port cannot sit behind the pty fault proxy. ``--corrupt`` takes several
  rates (default 0.01 %, 0.1 % and 1 %, row 23): one soak per rate, one row each, with the
  re-arms split by cause (an unplug, line noise, a bumper), the fraction of ticks that got a
  fresh state, the driver's resends and the acknowledged steps lost;
* unplugs: every ``--unplug-every`` simulated seconds the cable is pulled (the port raises
  as a vanished USB adapter does) for ``--unplug-for`` seconds, then put back; the driver
  reconnects through the loop's back-off and an operator re-arms the latched stop one second
  after the link is restored (bumper latches are re-armed the same way once clear). A stale
  link that recovers by itself within ``loop.link_latch_after_s`` needs no re-arm.

Demonstrations are the scripted demonstrator's (wall-follow-left), in episodes of
``--episode`` seconds with the robot put back at the task start between them.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import sys
import tempfile
import threading
import time
from array import array
from collections import deque
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import drivers.link  # noqa: E402  (bench scripts run from a checkout)
import drivers.scout  # noqa: E402  (bench scripts run from a checkout)
from bench._common import write_result  # noqa: E402  (bench scripts run from a checkout)
from scoutd.robot import open_robot, sim_url  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.demo import DemoPlan, DemoSession, RecordingListener  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.loop import ConnectSettings, ControlLoop  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.recorder import Recorder  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.recording import open_recording  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.safety import ResetRefusedError, SafetyLayer  # noqa: E402  (bench scripts run from a checkout)
from scoutd.runtime.sources import ScriptedSource  # noqa: E402  (bench scripts run from a checkout)
from scoutd.service.config import LoopSection  # noqa: E402  (bench scripts run from a checkout)
from sim_backend import protocol_scoutsim  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.demonstrators import make_demonstrator  # noqa: E402  (bench scripts run from a checkout)
from sim_backend.world import Pose, World  # noqa: E402  (bench scripts run from a checkout)

TASK = "wall-follow-left"
WORLD = "straight-wall"
RATE_HZ = 10.0
#: Samples of memory and threads are taken this often (simulated seconds).
SAMPLE_EVERY_S = 60.0
#: The operator re-arms this long after a latch, once the cause is gone (simulated seconds).
REARM_AFTER_S = 1.0


def rss_kb() -> int:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def os_threads() -> int:
    return len(os.listdir("/proc/self/task"))


#: Cable chunks kept for the timeline of a noise-caused latch (the last few seconds of traffic).
TRACE_CHUNKS = 600


class NoisyCable:
    """Replaces bytes on the emulated port at ``rate`` per byte, both ways (seeded).

    Keeps the last ``TRACE_CHUNKS`` chunks it carried (simulated time, direction, size, the
    damaged positions with their bytes before and after, the chunk's first bytes), so that a
    latch caused by noise can be explained afterwards.
    """

    def __init__(self, rate: float, seed: int) -> None:
        self.rate = rate
        self.rng = random.Random(seed)
        self.corrupted = 0
        self.bytes = 0
        self.clock = None
        self.trace: deque = deque(maxlen=TRACE_CHUNKS)
        self._read = protocol_scoutsim.Serial.read
        self._write = protocol_scoutsim.Serial.write

    def _damage(self, data: bytes, direction: str) -> bytes:
        out = bytearray(data)
        damage = []
        for i in range(len(out)):
            if self.rng.random() < self.rate:
                before = out[i]
                out[i] ^= self.rng.randrange(1, 256)
                damage.append((i, before, out[i]))
                self.corrupted += 1
        self.bytes += len(out)
        if out and self.clock is not None:
            self.trace.append((self.clock.now(), direction, len(out), damage, bytes(data[:16])))
        return bytes(out)

    def install(self) -> None:
        cable = self

        def read(port, size=1):
            return cable._damage(cable._read(port, size), "in")

        def write(port, data):
            cable._write(port, cable._damage(bytes(data), "out"))
            return len(data)

        protocol_scoutsim.Serial.read = read
        protocol_scoutsim.Serial.write = write

    def remove(self) -> None:
        protocol_scoutsim.Serial.read = self._read
        protocol_scoutsim.Serial.write = self._write


class SimulatedTime:
    """``time`` as the driver sees it, running on the simulation's clock.

    The driver measures reply deadlines with ``time.monotonic()``; on virtual time that would
    let a timed-out read spin the simulated clock forward by seconds per real 0.2 s. Giving the
    driver modules the simulation's clock keeps every deadline in simulated seconds.
    """

    def __init__(self, clock) -> None:
        self._clock = clock

    def monotonic(self) -> float:
        return self._clock.now()

    def sleep(self, dt_s: float) -> None:
        self._clock.sleep(dt_s)

    def __getattr__(self, name: str):
        return getattr(time, name)


class AcknowledgingListener(RecordingListener):
    """The recording listener, noting each step whose ``write_step`` returned (an ack)."""

    def __init__(self, recorder: Recorder) -> None:
        super().__init__(recorder)
        self.acked_controller_ms = array("q")

    def on_tick(self, tick) -> None:
        before = self.steps_written
        super().on_tick(tick)
        if self.steps_written > before:
            self.acked_controller_ms.append(tick.state.controller_time_ms)


class Operator:
    """Pulls and replugs the cable on schedule, re-arms latches, samples memory and threads."""

    def __init__(
        self,
        loop: ControlLoop,
        sim,
        *,
        unplug_every_s: float,
        unplug_for_s: float,
        warmup_s: float,
        cable: NoisyCable | None = None,
    ) -> None:
        self.loop = loop
        self.sim = sim
        self.cable = cable
        #: For each latch that line noise caused: its timeline (see ``_noise_timeline``).
        self.noise_latches: list[dict] = []
        #: The latch in progress: when it began, the last fresh state before it, the first after.
        self._latch_timeline: dict | None = None
        self.last_fresh_s: float | None = None
        self.unplug_every_s = unplug_every_s
        self.unplug_for_s = unplug_for_s
        self.warmup_s = warmup_s
        self.start_s = loop.clock.now()
        self.next_unplug_s = self.start_s + unplug_every_s
        self.replug_at_s: float | None = None
        self.latched_since_s: float | None = None
        self.unplugs = 0
        self.rearms = 0
        #: Re-arms by cause: "unplug" (a link_down since the latch began), "noise" (a link-loss
        #: latch with no unplug behind it), or the latch reason (e.g. "bumper").
        self.rearms_by_cause: dict[str, int] = {}
        self.unplug_behind_latch = False
        self.fresh_ticks = 0
        self.ticks = 0
        self.refused_rearms = 0
        self.events: dict[str, int] = {}
        self.samples: list[dict] = []
        self.next_sample_s = self.start_s

    def _noise_timeline(self, now: float) -> dict:
        """What the cable carried from shortly before the last fresh state ahead of the latch
        up to its re-arm, and how long the link went without an intact reply."""
        onset = self._latch_timeline or {}
        last_fresh = onset.get("last_fresh_s")
        since = (last_fresh if last_fresh is not None else now) - 0.15
        chunks = [] if self.cable is None else [c for c in self.cable.trace if c[0] >= since]
        back = onset.get("first_fresh_s")
        return {
            "latched_at_s": round(onset.get("onset_s", now) - self.start_s, 3),
            "without_intact_reply_s": None if last_fresh is None or back is None else round(back - last_fresh, 3),
            "chunks": [
                {
                    "t_s": round(t - self.start_s, 4),
                    "dir": direction,
                    "bytes": size,
                    "damaged": [f"{pos}:{before:02x}->{after:02x}" for pos, before, after in damage],
                    "head": head.hex(" "),
                }
                for t, direction, size, damage, head in chunks
            ],
        }

    def on_tick(self, tick) -> None:
        now = self.loop.clock.now()
        self.ticks += 1
        self.fresh_ticks += tick.state is not None
        if tick.state is not None:
            self.last_fresh_s = now
            if self._latch_timeline is not None and self._latch_timeline.get("first_fresh_s") is None:
                self._latch_timeline["first_fresh_s"] = now
        for event in tick.events:
            self.events[event.kind] = self.events.get(event.kind, 0) + 1
            if event.kind == "link_down":
                self.unplug_behind_latch = True
        if self.replug_at_s is None and now >= self.next_unplug_s:
            self.sim.unplug()
            self.unplugs += 1
            self.replug_at_s = now + self.unplug_for_s
            self.next_unplug_s += self.unplug_every_s
        elif self.replug_at_s is not None and now >= self.replug_at_s:
            self.sim.replug()
            self.replug_at_s = None
        if tick.latched is None:
            self.latched_since_s = None
            self.unplug_behind_latch = self.replug_at_s is not None
        elif self.latched_since_s is None:
            self.latched_since_s = now
            if tick.latched == "link_lost" and not self.unplug_behind_latch:
                self._latch_timeline = {"onset_s": now, "last_fresh_s": self.last_fresh_s, "first_fresh_s": None}
        elif now - self.latched_since_s >= REARM_AFTER_S and self.replug_at_s is None:
            try:
                reason = tick.latched
                self.loop.safety.reset(now)
                self.rearms += 1
                cause = ("unplug" if self.unplug_behind_latch else "noise") if reason == "link_lost" else reason
                if cause == "noise":
                    self.noise_latches.append(self._noise_timeline(now))
                self._latch_timeline = None
                self.rearms_by_cause[cause] = self.rearms_by_cause.get(cause, 0) + 1
                self.unplug_behind_latch = False
            except ResetRefusedError:
                self.refused_rearms += 1
            self.latched_since_s = now
        if now >= self.next_sample_s:
            self.samples.append(
                {
                    "sim_s": round(now - self.start_s, 1),
                    "rss_kb": rss_kb(),
                    "python_threads": threading.active_count(),
                    "os_threads": os_threads(),
                }
            )
            self.next_sample_s += SAMPLE_EVERY_S


def soak(
    hours: float,
    corrupt: float,
    unplug_every_s: float,
    unplug_for_s: float,
    episode_s: float,
    warmup_s: float,
    seed: int,
) -> dict:
    duration_s = hours * 3600.0
    work = Path(tempfile.mkdtemp(prefix="scout-soak-"))
    cable = NoisyCable(corrupt, seed)
    url = sim_url(WORLD, seed=seed, virtual=True, link=f"soak-{os.getpid()}")
    # The daemon's reply deadline and thresholds (scoutd.service.daemon).
    settings = LoopSection()
    robot = open_robot(url, reply_timeout_s=settings.link_stale_s / 2)
    sim = robot.sim  # the first port's handle on the shared emulator survives every reconnect
    world = World.load(WORLD)
    start_pose = world.task_start(TASK)
    loop = ControlLoop(
        robot.driver,
        SafetyLayer(),
        rate_hz=RATE_HZ,
        clock=robot.clock,
        connect=ConnectSettings(zero_odometry=True),
        link_stale_s=settings.link_stale_s,
        link_latch_after_s=settings.link_latch_after_s,
    )
    recorder = Recorder(work / "soak.mcap", {"task": TASK, "world": WORLD, "soak": True}, clock=robot.clock.now)
    listener = AcknowledgingListener(recorder)
    source = ScriptedSource(lambda n: make_demonstrator(TASK, world, seed * 1000 + n), lambda: Pose(*robot.true_pose()))
    reset_s = 5.0
    episodes = max(1, int(duration_s // (episode_s + reset_s)))
    plan = DemoPlan(episodes=episodes, episode_time_s=episode_s, reset_time_s=reset_s)
    operator = Operator(
        loop, sim, unplug_every_s=unplug_every_s, unplug_for_s=unplug_for_s, warmup_s=warmup_s, cable=cable
    )
    cable.clock = robot.clock
    loop.add_listener(operator)
    session = DemoSession(loop, source, listener, plan, reset_hook=lambda _n: sim.robot.place(start_pose))
    wall_start = time.monotonic()
    simulated = SimulatedTime(robot.clock)
    drivers.scout.time = drivers.link.time = simulated
    cable.install()
    try:
        reports = session.run()
    finally:
        cable.remove()
        drivers.scout.time = drivers.link.time = time
        robot.close()
    wall_s = time.monotonic() - wall_start
    simulated_s = loop.clock.now() - operator.start_s
    counters = robot.driver.counters

    recording = open_recording(work / "soak.mcap")
    readable = {s["controller_time_ms"] for e in recording.episodes.values() for s in e.steps}
    acked = set(listener.acked_controller_ms)
    lost = len(acked - readable)
    after_warmup = [s for s in operator.samples if s["sim_s"] >= warmup_s]
    base, last = after_warmup[0], after_warmup[-1]
    figures = {
        "simulated_s": round(simulated_s, 1),
        "wall_s": round(wall_s, 1),
        "speed_up": round(simulated_s / wall_s, 1),
        "how": "virtual-time scoutsim:// emulator, real driver/loop/safety/recorder, bytes corrupted by wrapping "
        "the emulated port, unplugged through its unplug()/replug() hooks",
        "corrupt_rate": corrupt,
        "bytes_on_cable": cable.bytes,
        "bytes_corrupted": cable.corrupted,
        "unplugs": operator.unplugs,
        "reconnects": loop.stats.reconnects,
        "link_errors": loop.stats.link_errors,
        "reply_timeouts": loop.stats.reply_timeouts,
        "resends": counters.resends,
        "resends_per_min": round(counters.resends / (simulated_s / 60.0), 2),
        "stale_recovered": loop.stats.stale_recovered,
        "stale_latched": loop.stats.stale_latched,
        "fresh_tick_fraction": round(operator.fresh_ticks / max(operator.ticks, 1), 5),
        "rearms": operator.rearms,
        "rearms_by_cause": operator.rearms_by_cause,
        "noise_rearms_per_h": round(operator.rearms_by_cause.get("noise", 0) / (simulated_s / 3600.0), 2),
        "refused_rearms": operator.refused_rearms,
        "noise_latches": operator.noise_latches,
        "events": operator.events,
        "episodes": len(reports),
        "ticks": loop.stats.ticks,
        "acknowledged_steps": len(acked),
        "readable_steps": len(readable),
        "lost_acknowledged_steps": lost,
        "recording_recovered": recording.torn,  # torn: it needed recovery
        "rss_warmup_kb": base["rss_kb"],
        "rss_end_kb": last["rss_kb"],
        "rss_growth_pct": round(100.0 * (last["rss_kb"] - base["rss_kb"]) / base["rss_kb"], 2),
        "rss_max_kb": max(s["rss_kb"] for s in after_warmup),
        "python_threads": sorted({s["python_threads"] for s in after_warmup}),
        "os_threads": sorted({s["os_threads"] for s in after_warmup}),
        "thread_count_constant": len({(s["python_threads"], s["os_threads"]) for s in after_warmup}) == 1,
        "warmup_s": warmup_s,
        "samples": operator.samples,
    }
    shutil.rmtree(work, ignore_errors=True)
    return figures


#: Row 23's corrupted-byte rates: 0.01 %, 0.1 %, 1 %.
SWEEP_RATES = (0.0001, 0.001, 0.01)
ROW_HEADER = (
    f"{'corrupt':>8} {'re-arms/h noise':>15} {'re-arms/h all':>13} {'fresh ticks':>11} "
    f"{'resends/min':>11} {'stale ridden':>12} {'stale latched':>13} {'lost steps':>10} {'RSS +%':>7}"
)


def row(figures: dict) -> str:
    per_h = 3600.0 / figures["simulated_s"]
    return (
        f"{figures['corrupt_rate']:>8.2%} {figures['noise_rearms_per_h']:>15.1f} "
        f"{figures['rearms'] * per_h:>13.1f} {figures['fresh_tick_fraction']:>11.2%} "
        f"{figures['resends_per_min']:>11.1f} {figures['stale_recovered']:>12} {figures['stale_latched']:>13} "
        f"{figures['lost_acknowledged_steps']:>10} {figures['rss_growth_pct']:>7.2f}"
    )


def print_noise_latch(latch: dict) -> None:
    """One noise-caused latch: when, how long without an intact reply, and the cable's traffic
    from just before the last fresh state (damaged bytes as position:before->after)."""
    print(
        f"{'noise latch':>26}: at {latch['latched_at_s']:.3f} s, "
        f"{latch['without_intact_reply_s']} s without an intact reply"
    )
    for chunk in latch["chunks"]:
        damaged = f" DAMAGED {' '.join(chunk['damaged'])}" if chunk["damaged"] else ""
        print(f"{'':>28}{chunk['t_s']:>10.4f} {chunk['dir']:>3} {chunk['bytes']:>5} B  {chunk['head']}{damaged}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="Simulated hours of demonstrations with corrupted bytes and unplugs (reliability rows 22, 23).",
        epilog="example: .venv/bin/python bench/soak.py --hours 1 --corrupt 0.0001 0.001 0.01",
    )
    parser.add_argument("--hours", type=float, default=1.0, help="simulated hours per rate (default %(default)s)")
    parser.add_argument(
        "--corrupt",
        type=float,
        nargs="+",
        default=list(SWEEP_RATES),
        help="corrupted-byte rates, one soak each (default %(default)s)",
    )
    parser.add_argument(
        "--unplug-every", type=float, default=180.0, help="simulated s between unplugs (default %(default)s)"
    )
    parser.add_argument("--unplug-for", type=float, default=2.0, help="simulated s unplugged (default %(default)s)")
    parser.add_argument("--episode", type=float, default=55.0, help="simulated s per episode (default %(default)s)")
    parser.add_argument(
        "--warmup", type=float, default=300.0, help="simulated s before the RSS baseline (default %(default)s)"
    )
    parser.add_argument("--seed", type=int, default=22)
    parser.add_argument(
        "--show-latches",
        type=int,
        default=3,
        help="print the cable timeline of this many noise-caused latches per rate (default %(default)s)",
    )
    args = parser.parse_args(argv)
    if not all(0.0 <= rate < 1.0 for rate in args.corrupt):
        parser.error(f"--corrupt rates are fractions of bytes in [0, 1), got {args.corrupt}")
    if args.warmup >= args.hours * 3600.0:
        parser.error(f"--warmup {args.warmup:g} s leaves nothing of {args.hours:g} simulated h to measure; shorten it")
    runs = []
    for rate in args.corrupt:
        figures = soak(args.hours, rate, args.unplug_every, args.unplug_for, args.episode, args.warmup, args.seed)
        runs.append(figures)
        shown = {k: v for k, v in figures.items() if k not in ("samples", "how", "noise_latches")}
        print(f"-- corrupt rate {rate:.2%}")
        for key, value in shown.items():
            print(f"{key:>26}: {value}")
        for latch in figures["noise_latches"][: args.show_latches]:
            print_noise_latch(latch)
    print()
    print(ROW_HEADER)
    for figures in runs:
        print(row(figures))
    path = write_result("soak", {"rates": args.corrupt, "hours_per_rate": args.hours, "runs": runs})
    print(f"{'written':>26}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
