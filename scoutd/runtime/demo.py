"""A demonstration session: episodes of a person (or a scripted stand-in) driving the robot,
recorded as they happen.

Owns: the episode schedule (episode time, reset time between episodes, the person's
next / re-record / stop buttons), the ``RecordingListener`` that turns each control tick into
recorded steps, labels and events, and the per-episode statistics (achieved loop rate, late
ticks, safety events). Must never: decide motion (the source and the safety layer do), rewrite
a recorded step (a re-recorded episode is marked discarded, never deleted), or know whether the
robot is simulated (a ``reset_hook`` supplied by the caller repositions a simulated robot).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from scoutd.runtime.loop import ControlLoop, IdleSource, Tick
from scoutd.runtime.recorder import Recorder

log = logging.getLogger("scoutd.demo")


class RecordingListener:
    """Writes every tick of the open episode to the recorder; events go in between episodes too."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.recording = False
        self._episode_first_tick: int | None = None
        self._episode_late = 0
        self._episode_ticks = 0
        self._episode_first_s: float | None = None
        self._episode_last_s: float | None = None
        self.steps_written = 0
        #: (episode id, stats) of an episode still open when the listener was stopped.
        self.interrupted_episode: tuple[int, dict] | None = None

    def begin(self, tags=()) -> int:
        episode = self.recorder.begin_episode(tags)
        self.recording = True
        self._episode_late = 0
        self._episode_ticks = 0
        self._episode_first_s = self._episode_last_s = None
        return episode

    def _stats(self) -> dict:
        span = (self._episode_last_s or 0.0) - (self._episode_first_s or 0.0)
        rate = (self._episode_ticks - 1) / span if self._episode_ticks > 1 and span > 0 else 0.0
        return {"loop_rate_hz": round(rate, 3), "late_ticks": self._episode_late}

    def end(self, status: str = "complete") -> dict:
        self.recording = False
        return self.recorder.end_episode(self._stats(), status=status)

    def discard(self) -> None:
        self.recording = False
        self.recorder.discard_episode()

    def on_tick(self, tick: Tick) -> None:
        for event in tick.events:
            self.recorder.write_event(f"safety.{event.kind}", dict(event.detail), host_monotonic_s=event.time_s)
        if not self.recording or tick.state is None:
            return
        right, left = tick.command if tick.command is not None else (0, 0)
        self.recorder.write_step(
            {
                "host_monotonic_s": tick.host_monotonic_s,
                "state": tick.state.to_dict(),
                "cmd": {"right": right, "left": left},
                "source": tick.source,
                "joystick": dict(tick.joystick) if tick.joystick is not None else None,
                "true_pose": tick.annotations.get("true_pose"),
            }
        )
        if "label" in tick.annotations:
            self.recorder.write_label(self._episode_ticks, bool(tick.annotations["label"]))
        self._episode_ticks += 1
        self._episode_late += tick.skipped_before
        if self._episode_first_s is None:
            self._episode_first_s = tick.host_monotonic_s
        self._episode_last_s = tick.host_monotonic_s
        self.steps_written += 1

    def stop(self) -> None:
        """The loop is shutting down: an episode still open was cut short (Ctrl-C, a fault)."""
        if self.recording:
            episode = self.recorder.episode
            stats = self.end(status="interrupted")
            if episode is not None:  # always so while recording: an episode is open
                self.interrupted_episode = (episode, stats)
        self.recorder.close()


@dataclass
class EpisodeReport:
    episode: int
    status: str  # "complete", "interrupted" (Ctrl-C cut it; its steps are kept), "discarded"
    steps: int
    duration_s: float
    stats: dict = field(default_factory=dict)


@dataclass
class DemoPlan:
    episodes: int = 3
    episode_time_s: float = 40.0
    reset_time_s: float = 3.0
    tags: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not (isinstance(self.episodes, int) and self.episodes >= 1):
            raise ValueError(f"episodes must be a whole number >= 1, got {self.episodes!r}")
        if not self.episode_time_s > 0:
            raise ValueError(f"episode time must be > 0 s, got {self.episode_time_s!r}")
        if not self.reset_time_s >= 0:
            raise ValueError(f"reset time must be >= 0 s, got {self.reset_time_s!r}")


class DemoSession:
    """Run ``plan.episodes`` episodes with ``source`` driving, recording through ``listener``.

    ``reset_hook(episode)`` is called at the start of each reset period (between episodes);
    in simulation it puts the robot back at the task's start, on a real robot it is None and
    the person repositions the robot. ``on_status(text)`` receives the live status line.
    """

    def __init__(
        self,
        loop: ControlLoop,
        source,
        listener: RecordingListener,
        plan: DemoPlan,
        *,
        reset_hook: Callable[[int], None] | None = None,
        on_status: Callable[[str], None] | None = None,
        manage_loop: bool = True,
    ) -> None:
        self.loop = loop
        self.source = source
        self.listener = listener
        self.plan = plan
        self.reset_hook = reset_hook
        self.on_status = on_status
        self.reports: list[EpisodeReport] = []
        self.stopped_by_user = False
        #: True when Ctrl-C (KeyboardInterrupt) ended the session; the cut episode is "interrupted".
        self.interrupted = False
        #: False when the loop belongs to someone else (the daemon): no connect, no shutdown.
        self.manage_loop = manage_loop
        self._cancel = False

    def cancel(self) -> None:
        """End the session after the current tick (thread-safe)."""
        self._cancel = True

    def _status(self, tick: Tick, episode: int, left_s: float, phase: str) -> None:
        if self.on_status is None:
            return
        nearest = min(tick.state.sonar_ranges_in) if tick.state is not None else None
        js = tick.joystick or {}
        deadman = "held" if js.get("deadman") else "released"
        safety = tick.latched or "ok"
        self.on_status(
            f"episode {episode + 1}/{self.plan.episodes} {phase} {left_s:5.1f} s left | "
            f"{self.loop.stats.achieved_rate_hz():4.1f} Hz | nearest sonar "
            f"{nearest if nearest is not None else '-':>3} in | deadman {deadman} | safety {safety}"
        )

    def _run_phase(self, duration_s: float, episode: int, phase: str) -> str:
        """Tick for ``duration_s``; returns why it ended: "time", "next", "rerecord", "stop" (the
        person's stop press), "cancelled" (``cancel``, or the loop told to stop: an operator's
        stop, SIGTERM), "finished" (a scripted demonstrator reached the end of its path)."""
        start = self.loop.clock.now()
        outcome = {"why": "time"}

        def until(tick: Tick) -> bool:
            left = duration_s - (self.loop.clock.now() - start)
            self._status(tick, episode, max(0.0, left), phase)
            if self._cancel:
                outcome["why"] = "cancelled"
                return True
            for word in ("stop", "rerecord", "next"):
                if word in tick.control:
                    outcome["why"] = word
                    return True
            if phase == "recording" and getattr(self.source, "finished", False):
                outcome["why"] = "finished"
                return True
            return False

        self.loop.run(duration_s=duration_s, connect=False, until=until, shutdown=False)
        if self.loop.stopping:
            outcome["why"] = "cancelled"
        return outcome["why"]

    def run(self) -> list[EpisodeReport]:
        """Connect, run every episode, and always end with the robot stopped and the file closed.

        A KeyboardInterrupt is passed on after the open episode is ended as "interrupted"
        (its steps are valid; it did not run its course) and ``interrupted`` is set.
        """
        try:
            if self.manage_loop:
                self.loop.connect()
            self.loop.add_listener(self.listener)
            episode_index = 0
            while episode_index < self.plan.episodes:
                if self.reset_hook is not None:
                    self.reset_hook(episode_index)
                self.loop.set_source(IdleSource())
                if self.plan.reset_time_s > 0:
                    self._run_phase(self.plan.reset_time_s, episode_index, "reset")
                    if self.loop.stopping or self._cancel:
                        self.stopped_by_user = True
                        break
                self.loop.zero_odometry()  # each episode's odometry starts at its own origin
                restart = getattr(self.source, "restart", None)
                if restart is not None:
                    restart()
                episode_id = self.listener.begin(self.plan.tags)
                self.loop.set_source(self.source)
                why = self._run_phase(self.plan.episode_time_s, episode_index, "recording")
                self.loop.set_source(IdleSource())
                if why == "rerecord":
                    self.listener.discard()
                    self.reports.append(EpisodeReport(episode_id, "discarded", 0, 0.0))
                    log.info("event=episode_discarded episode=%d", episode_id)
                    continue
                # cut short from outside, the episode did not run its course (train
                # --exclude-interrupted leaves it out); the person's own stop press ends it whole
                status = "interrupted" if why == "cancelled" else "complete"
                stats = self.listener.end(status)
                self.reports.append(
                    EpisodeReport(episode_id, status, stats.get("steps", 0), stats.get("duration_s", 0.0), stats)
                )
                log.info(
                    "event=episode_%s episode=%d steps=%s",
                    "end" if status == "complete" else status,
                    episode_id,
                    stats.get("steps"),
                )
                episode_index += 1
                if why in ("stop", "cancelled"):
                    self.stopped_by_user = True
                    break
        except KeyboardInterrupt:
            self.interrupted = True
            raise
        finally:
            self.loop.set_source(IdleSource())
            if self.manage_loop:
                self.loop.shutdown()  # stops the listeners too: the recorder is closed
            else:
                self.loop.remove_listener(self.listener)
                self.listener.stop()
            if self.listener.interrupted_episode is not None:
                episode_id, stats = self.listener.interrupted_episode
                self.reports.append(
                    EpisodeReport(episode_id, "interrupted", stats.get("steps", 0), stats.get("duration_s", 0.0), stats)
                )
                log.info("event=episode_interrupted episode=%d steps=%s", episode_id, stats.get("steps"))
        return self.reports
