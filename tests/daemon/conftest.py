"""The rig for the daemon's fault tests: the real ``scoutd --config`` in its own process, the
emulated Scout on a real pty, the fault proxy between them, and a fake systemd.

Owns: the fixtures (``rig``: emulator + proxy + config + notify socket; ``bare_rig``: the same
with no robot attached yet), the helpers that start the daemon as systemd would (NOTIFY_SOCKET,
WATCHDOG_USEC and WATCHDOG_PID set; WatchdogSec read from ``systemd/scoutd.service``), the
wire tap that decodes what really crossed the cable, a person holding the driver's seat, and
the fault hooks a test may load into the daemon's process (a frozen loop, a stepped wall
clock). Must never: import the daemon's internals to drive it (everything goes through its
socket, its signals and the cable), or leave a daemon, emulator or proxy running.

Every wait here is a cap (``WAIT_S`` or a bound computed from configured constants), never a
figure; tests print the figures and assert behaviour.
"""

from __future__ import annotations

import grp
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from firmware_proto.errors import ScoutError
from firmware_proto.framing import Frame, FrameFinder
from firmware_proto.messages import MessageType, StateReply, decode_command, decode_reply
from scoutd.service.control_client import ControlClient
from scoutd.service.daemon import SOCKET_TELEOP_HOLD_S
from sim_backend.fault_proxy import HOST_TO_ROBOT, FaultProxy
from sim_backend.pty_server import EmulatorThread
from support import parse_unit

REPO = Path(__file__).resolve().parents[2]
UNIT_PATH = REPO / "systemd" / "scoutd.service"
PYTHON = sys.executable
#: Upper bound on any wait for a process, a datagram or the emulator; only ever a cap.
WAIT_S = 15.0
#: A person's stick is sent this often, well inside the daemon's hold time for socket teleop.
TELEOP_PERIOD_S = SOCKET_TELEOP_HOLD_S / 3


# Other test folders have a conftest.py too, and pytest imports each one as "conftest"; the
# test modules here import their helpers by this unique name instead.
sys.modules["daemon_rig"] = sys.modules[__name__]


def wait_for(predicate, wait_s: float = WAIT_S, step_s: float = 0.01) -> bool:
    deadline = time.monotonic() + wait_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(step_s)
    return True


# -- the unit file ---------------------------------------------------------------------------------


def unit_service() -> dict[str, list[str]]:
    return parse_unit(UNIT_PATH.read_text())["Service"]


def unit_seconds(key: str) -> float:
    """A time setting of the [Service] section in seconds (the unit writes plain seconds)."""
    value = unit_service()[key][-1]
    return float(value.removesuffix("s"))


# -- a fake systemd ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Datagram:
    time_s: float
    lines: tuple[str, ...]

    def has(self, line: str) -> bool:
        return line in self.lines

    def status(self) -> str | None:
        return next((ln.removeprefix("STATUS=") for ln in self.lines if ln.startswith("STATUS=")), None)


class NotifyCapture:
    """An AF_UNIX datagram socket standing in for systemd's NOTIFY_SOCKET; keeps every message."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind(str(path))
        self._sock.settimeout(0.05)
        self._lock = threading.Lock()
        self._datagrams: list[Datagram] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-systemd", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self._datagrams.append(Datagram(time.monotonic(), tuple(data.decode().split("\n"))))

    def datagrams(self, line: str | None = None, *, since_s: float = float("-inf")) -> list[Datagram]:
        with self._lock:
            found = list(self._datagrams)
        return [d for d in found if d.time_s >= since_s and (line is None or d.has(line))]

    def statuses(self) -> list[str]:
        return [s for d in self.datagrams() if (s := d.status()) is not None]

    def wait_for(self, line: str, *, since_s: float = float("-inf"), wait_s: float = WAIT_S) -> Datagram | None:
        found: list[Datagram] = []
        wait_for(lambda: bool(found.extend(self.datagrams(line, since_s=since_s)) or found), wait_s)
        return found[0] if found else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._sock.close()


# -- the cable ---------------------------------------------------------------------------------------


class RobotWire:
    """A proxy tap: every command as the robot received it and every reply as the robot sent
    it, each with the host's monotonic time. Runs in the proxy's thread."""

    def __init__(self) -> None:
        self._to_robot = FrameFinder()
        self._from_robot = FrameFinder()
        self.commands: list[tuple[float, object]] = []
        self.replies: list[tuple[float, int, object]] = []
        #: Frames to the robot that failed a framing check, or decoded to no known command.
        self.bad_to_robot = 0
        self.bytes_to_robot = 0

    def __call__(self, direction: str, received: bytes, delivered: bytes) -> None:
        now = time.monotonic()
        if direction == HOST_TO_ROBOT:
            self.bytes_to_robot += len(delivered)
            for item in self._to_robot.feed(delivered):
                if not isinstance(item, Frame):
                    self.bad_to_robot += 1
                    continue
                try:
                    self.commands.append((now, decode_command(item)))
                except ScoutError:
                    self.bad_to_robot += 1
        else:
            for item in self._from_robot.feed(received):
                if isinstance(item, Frame):
                    try:
                        reply = decode_reply(item)
                    except ScoutError:
                        continue
                    self.replies.append((now, item.type, reply.state if isinstance(reply, StateReply) else None))

    def vms(self, since_s: float = float("-inf"), until_s: float = float("inf")) -> list[tuple[float, int, int]]:
        """(time, right, left) of every VM the robot received in [since_s, until_s)."""
        return [
            (t, c.right_wheel, c.left_wheel)
            for t, c in list(self.commands)
            if c.TYPE == MessageType.VM and since_s <= t < until_s
        ]

    def moving_vms(self, since_s: float = float("-inf"), until_s: float = float("inf")) -> list[tuple[float, int, int]]:
        return [v for v in self.vms(since_s, until_s) if v[1] or v[2]]

    def kinds(self, since_s: float = float("-inf")) -> list[str]:
        return [type(c).__name__ for t, c in list(self.commands) if t >= since_s]


def wheels_at_rest(emu: EmulatorThread) -> bool:
    with emu.lock:
        emu.controller.advance_to(emu.controller.clock.now())
        right, left = emu.controller.wheel_drives
        return right.speed == left.speed == 0.0 and emu.robot.wheel_speeds_m_s == (0.0, 0.0)


def wheel_targets(emu: EmulatorThread) -> tuple[float, float]:
    with emu.lock:
        right, left = emu.controller.wheel_drives
        return right.target_speed, left.target_speed


def deceleration_s(emu: EmulatorThread) -> float:
    """How long the emulated wheels need to brake from where they are (or are heading) to 0."""
    with emu.lock:
        return max(max(abs(w.speed), abs(w.target_speed)) / w.acceleration for w in emu.controller.wheel_drives)


# -- fault hooks loaded into the daemon's process ------------------------------------------------------

#: SIGUSR1 freezes the control loop inside its next tick, SIGUSR2 thaws it: a loop stuck in a
#: tick (row 14) without stopping the rest of the process, as a SIGSTOP would.
FREEZE_HOOK = """
import signal, threading, time
from scoutd.runtime import loop as _loop
_frozen = threading.Event()
signal.signal(signal.SIGUSR1, lambda *_: _frozen.set())
signal.signal(signal.SIGUSR2, lambda *_: _frozen.clear())
_step = _loop.ControlLoop.step
def _frozen_step(self, *args, **kwargs):
    while _frozen.is_set():
        time.sleep(0.01)
    return _step(self, *args, **kwargs)
_loop.ControlLoop.step = _frozen_step
"""

#: The wall clock (time.time) jumps an hour ahead on SIGUSR1 and two hours back on SIGUSR2,
#: as an NTP step or a hand-set clock would (row 18). Monotonic time is untouched.
CLOCK_STEP_HOOK = """
import signal, time
WALL_CLOCK_STEP_S = 3600.0
_real_time = time.time
_offset = [0.0]
def _stepped_time():
    return _real_time() + _offset[0]
time.time = _stepped_time
def _ahead(*_):
    _offset[0] += WALL_CLOCK_STEP_S
def _back(*_):
    _offset[0] -= 2 * WALL_CLOCK_STEP_S
signal.signal(signal.SIGUSR1, _ahead)
signal.signal(signal.SIGUSR2, _back)
"""

#: SIGUSR1 breaks the control socket's I/O thread at its next wake-up, outside any one client:
#: a bug the per-client guard cannot contain (the daemon must stop the robot and exit).
SERVER_BREAK_HOOK = """
import signal
from scoutd.service import control_socket as _cs
_broken = [False]
signal.signal(signal.SIGUSR1, lambda *_: _broken.__setitem__(0, True))
_flush_dirty = _cs.ControlServer._flush_dirty
def _breaking_flush_dirty(self):
    if _broken[0]:
        raise RuntimeError("the control server's I/O thread broke (test hook)")
    return _flush_dirty(self)
_cs.ControlServer._flush_dirty = _breaking_flush_dirty
"""

_RUN_DAEMON = "\nimport sys\nfrom scoutd.service.daemon import main\nsys.exit(main())\n"


# -- the daemon as a process ---------------------------------------------------------------------------


class DaemonProcess:
    """One ``scoutd --config FILE`` started as systemd would start it."""

    def __init__(
        self, config: Path, notify: NotifyCapture, log_path: Path, *, hook: str | None, watchdog_s: float
    ) -> None:
        self.config = config
        self.notify = notify
        self.log_path = log_path
        env = dict(
            os.environ,
            NOTIFY_SOCKET=str(notify.path),
            WATCHDOG_USEC=str(int(watchdog_s * 1e6)),
            PYTHONPATH=str(REPO),
            PYTHONUNBUFFERED="1",
        )
        env.pop("JOURNAL_STREAM", None)
        if hook is None:
            command = [PYTHON, "-m", "scoutd.service.daemon", "--config", str(config)]
        else:
            command = [PYTHON, "-c", hook + _RUN_DAEMON, "--config", str(config)]
        # systemd names the main process in WATCHDOG_PID; exec keeps the shell's pid, so the
        # daemon sees its own pid there, as under systemd.
        self._log = open(log_path, "ab")  # noqa: SIM115 -- lives as long as the daemon process, closed in stop()
        self.started_s = time.monotonic()
        self.popen = subprocess.Popen(
            ["/bin/sh", "-c", 'WATCHDOG_PID=$$ exec "$@"', "sh", *command],
            env=env,
            cwd=str(REPO),
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def wait_ready(self, wait_s: float = WAIT_S) -> Datagram:
        ready = self.notify.wait_for("READY=1", since_s=self.started_s, wait_s=wait_s)
        assert ready is not None, f"no READY from scoutd; its log:\n{self.log()}"
        return ready

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def signal(self, signum: int) -> None:
        self.popen.send_signal(signum)

    def wait(self, wait_s: float = WAIT_S) -> int:
        return self.popen.wait(timeout=wait_s)

    def close(self) -> None:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._log.close()


class Seat:
    """A person on the control socket holding the driver's seat, stick in hand."""

    def __init__(self, socket_path: str) -> None:
        self.client = ControlClient(socket_path, timeout_s=WAIT_S)
        self.client.request("seat", action="acquire")
        self._stick: dict | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_answered_s: float | None = None
        self.errors: list[str] = []

    def send(self, forward: float = 0.0, turn: float = 0.0, *, deadman: bool = True, turbo: bool = False) -> float:
        """One teleop message; returns the time its answer came (the daemon holds it by then)."""
        self.client.request("teleop", forward=forward, turn=turn, deadman=deadman, turbo=turbo)
        self.last_answered_s = time.monotonic()
        return self.last_answered_s

    def hold(self, forward: float, turn: float = 0.0, *, turbo: bool = False) -> None:
        """Keep sending this stick (deadman held) every TELEOP_PERIOD_S until ``release``."""
        self._stick = {"forward": forward, "turn": turn, "turbo": turbo}
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._stream, name="teleop-person", daemon=True)
            self._thread.start()

    def _stream(self) -> None:
        while not self._stop.is_set():
            try:
                self.send(**self._stick)
            except Exception as exc:  # the daemon died or refused: the test looks at errors
                self.errors.append(str(exc))
                return
            self._stop.wait(TELEOP_PERIOD_S)

    def go_silent(self) -> float:
        """Stop sending (the seat stays held); returns the time of the last answered message."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        return self.last_answered_s

    def close(self) -> None:
        self.go_silent()
        self.client.close()


def request(socket_path: str, cmd: str, **args):
    with ControlClient(socket_path, timeout_s=WAIT_S) as client:
        return client.request(cmd, **args)


def scoutctl(*argv: str, wait_s: float = WAIT_S * 4) -> subprocess.CompletedProcess:
    """The real ``scoutctl`` in its own process."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [PYTHON, "-m", "scoutd.cli", *argv], env=env, cwd=str(REPO), capture_output=True, text=True, timeout=wait_s
    )


# -- the rig ----------------------------------------------------------------------------------------


def _own_group() -> str:
    return grp.getgrgid(os.getgid()).gr_name


@dataclass
class Rig:
    """Everything one daemon test needs, all under ``tmp_path`` except the runtime directory.

    The runtime directory (control socket) is a short 0755 directory in /tmp: a socket path
    has a 107-byte limit, and pytest's tmp_path sits under a 0700 directory that an outsider
    (row 16) could not even traverse.
    """

    tmp_path: Path
    runtime_dir: Path
    emulator: EmulatorThread | None = None
    proxy: FaultProxy | None = None
    wire: RobotWire | None = None
    daemons: list[DaemonProcess] = field(default_factory=list)
    notifies: list[NotifyCapture] = field(default_factory=list)
    _others: list = field(default_factory=list)

    @property
    def robot_url(self) -> str:
        """Where the daemon finds the robot: the proxy's end of the cable."""
        return str(self.tmp_path / "scout")

    @property
    def socket_path(self) -> str:
        return str(self.runtime_dir / "control.sock")

    @property
    def state_dir(self) -> Path:
        return self.tmp_path / "state"

    def attach_robot(self, *, stall_replies: bool = False) -> None:
        """The emulator on its own pty, the fault proxy publishing ``robot_url`` in front of it.

        With ``stall_replies`` the proxy holds every reply from the moment the link appears."""
        self.emulator = EmulatorThread(link_path=self.tmp_path / "robot", seed=7).start()
        link = self.tmp_path / "scout.proxy" if stall_replies else Path(self.robot_url)
        self.proxy = FaultProxy(self.emulator.link_path, link, seed=3)
        self.wire = RobotWire()
        self.proxy.add_tap(self.wire)
        if stall_replies:
            self.proxy.stall("robot_to_host")
            os.symlink(link, self.robot_url)  # published only once the stall is in place

    def config(self, name: str = "scoutd.toml", *, text: str | None = None, **sections: dict) -> Path:
        """Write a config pointing scoutd at this rig; ``sections`` override or add keys."""
        path = self.tmp_path / name
        if text is None:
            values = {
                "robot": {"url": self.robot_url},
                "paths": {"state_dir": str(self.state_dir), "runtime_dir": str(self.runtime_dir)},
                "socket": {"path": self.socket_path, "group": _own_group()},
            }
            for section, keys in sections.items():
                values.setdefault(section, {}).update(keys)
            text = "".join(
                f"[{section}]\n" + "".join(f"{k} = {_toml(v)}\n" for k, v in keys.items()) + "\n"
                for section, keys in values.items()
            )
        path.write_text(text)
        return path

    def start_daemon(
        self,
        config: Path | None = None,
        *,
        hook: str | None = None,
        ready: bool = True,
        notify: NotifyCapture | None = None,
        watchdog_s: float | None = None,
    ) -> DaemonProcess:
        """Start the real scoutd; with ``ready`` wait for its READY datagram."""
        if notify is None:
            notify = self.new_notify()
        daemon = DaemonProcess(
            config or self.config(),
            notify,
            self.tmp_path / f"scoutd-{len(self.daemons)}.log",
            hook=hook,
            watchdog_s=unit_seconds("WatchdogSec") if watchdog_s is None else watchdog_s,
        )
        self.daemons.append(daemon)
        if ready:
            daemon.wait_ready()
        return daemon

    def new_notify(self) -> NotifyCapture:
        notify = NotifyCapture(self.tmp_path / f"notify-{len(self.notifies)}")
        self.notifies.append(notify)
        return notify

    def seat(self) -> Seat:
        seat = Seat(self.socket_path)
        self._others.append(seat)
        return seat

    def teardown(self) -> None:
        for seat in self._others:
            try:
                seat.close()
            except Exception:
                pass
        for daemon in self.daemons:
            daemon.close()
        for notify in self.notifies:
            notify.close()
        if self.proxy is not None:
            self.proxy.close()
        if self.emulator is not None:
            self.emulator.stop()
        shutil.rmtree(self.runtime_dir, ignore_errors=True)


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(value)


def _new_rig(tmp_path: Path) -> Rig:
    runtime_dir = Path(tempfile.mkdtemp(prefix="scoutd-", dir="/tmp"))
    os.chmod(runtime_dir, 0o755)
    (tmp_path / "state").mkdir()
    return Rig(tmp_path, runtime_dir)


@pytest.fixture
def bare_rig(tmp_path):
    """A rig with no robot attached yet (``rig.attach_robot()`` plugs it in)."""
    rig = _new_rig(tmp_path)
    try:
        yield rig
    finally:
        rig.teardown()
    assert rig.proxy is None or rig.proxy.error is None


@pytest.fixture
def rig(bare_rig):
    """The emulator behind the fault proxy, ready for a daemon to be started on it."""
    bare_rig.attach_robot()
    return bare_rig


# -- the event stream `scoutctl watch` reads ------------------------------------------------------


class EventLog:
    """Every event the daemon publishes, with the time it arrived (a subscriber in a thread)."""

    def __init__(self, socket_path: str) -> None:
        from scoutd.service.control_client import ControlTimeoutError

        self._timeout_error = ControlTimeoutError
        self._stream = ControlClient(socket_path, timeout_s=WAIT_S).subscribe(timeout_s=0.2)
        self._events: list[tuple[float, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="event-log", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                event = next(self._stream)
            except self._timeout_error:
                continue  # idle: look at the stop flag again
            except (StopIteration, OSError, RuntimeError):
                return  # the daemon went away
            self._events.append((time.monotonic(), event))

    def events(self, kind: str | None = None, *, since_s: float = float("-inf")) -> list[dict]:
        return [e for t, e in list(self._events) if t >= since_s and (kind is None or e["event"] == kind)]

    def wait_for(self, kind: str, *, since_s: float = float("-inf"), wait_s: float = WAIT_S) -> dict | None:
        wait_for(lambda: self.events(kind, since_s=since_s), wait_s)
        found = self.events(kind, since_s=since_s)
        return found[0] if found else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self._stream.close()


@pytest.fixture
def events(rig):
    """Subscribe to the daemon of ``rig`` once it runs: ``log = events()``."""
    logs: list[EventLog] = []

    def subscribe() -> EventLog:
        log = EventLog(rig.socket_path)
        logs.append(log)
        return log

    yield subscribe
    for log in logs:
        log.close()


# -- policies ---------------------------------------------------------------------------------------


def _wall_demo(steps: int = 300, episodes: int = 2, seed: int = 0):
    """A small left-wall demonstration: sonar 4 steady near 18 in, commands that correct it."""
    import numpy as np

    from scoutd.learning.dataset import DemoArrays

    rng = np.random.default_rng(seed)
    parts = []
    for episode in range(episodes):
        drift = np.cumsum(rng.normal(0.0, 0.3, steps))
        sonar = np.full((steps, 16), 255.0)
        for number, base, gain in ((3, 22.0, 0.3), (4, 18.0, 0.2), (5, 25.0, 0.3)):
            sonar[:, number] = base + gain * drift + rng.normal(0.0, 0.5, steps)
        sonar[:, 0] = 120.0 + 30.0 * np.sin(np.arange(steps) / 20.0) + rng.normal(0.0, 2.0, steps)
        sonar = np.clip(np.round(sonar), 6, 255)
        error = sonar[:, 4] - 18.0
        cmd = np.stack([100.0 + 3.0 * error, 100.0 - 3.0 * error], axis=1)
        parts.append(
            DemoArrays(
                sonar_in=sonar,
                cmd=cmd,
                episode=np.full(steps, episode, np.int64),
                t=np.arange(steps) * 0.1 + 1000.0 * episode,
                source=f"daemon-test-wall-{episode}",
            )
        )
    return DemoArrays.concatenate(parts)


@dataclass(frozen=True)
class Trained:
    result: object  # scoutd.learning.train.TrainResult
    selection: object  # scoutd.learning.selection.SelectionResult


@pytest.fixture(scope="session")
def trained() -> Trained:
    """A tiny trained policy (two epochs: only its shape matters to these tests)."""
    from scoutd.learning.selection import select
    from scoutd.learning.train import train

    demo = _wall_demo()
    selection = select(demo)
    return Trained(train(demo, selection, seeds=[0], epochs=2, progress=False), selection)


@pytest.fixture(scope="session")
def bundles(trained, tmp_path_factory) -> dict[str, Path]:
    """Model files: "good", "runaway" (finite outputs far beyond any wheel limit), "infinite"
    (outputs overflow to inf), "foreign" (another sonar numbering), "corrupt" (not a bundle)."""
    from scoutd.learning.bundle import load_bundle, save_bundle, write_bundle

    out = tmp_path_factory.mktemp("bundles")
    good = save_bundle(out / "good.safetensors", trained.result, trained.selection)
    paths = {"good": good}

    def variant(name: str, change) -> None:
        bundle = load_bundle(good)
        change(bundle)
        paths[name] = write_bundle(out / f"{name}.safetensors", bundle)

    def runaway(bundle):
        bundle["normalisation"]["output_mean"] = np.array([1e12, -1e12])

    def infinite(bundle):
        last = bundle["weights"][-1]
        last["weight"] = np.zeros_like(last["weight"])
        last["bias"] = np.ones_like(last["bias"])
        bundle["normalisation"]["output_std"] = np.array([1e308, 1e308])
        bundle["normalisation"]["output_mean"] = np.array([1e308, 1e308])

    def foreign(bundle):
        bundle["sonar_order"] = "sonar 0 at the back, numbers increasing clockwise"

    variant("runaway", runaway)
    variant("infinite", infinite)
    variant("foreign", foreign)
    corrupt = out / "corrupt.safetensors"
    corrupt.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    paths["corrupt"] = corrupt
    return paths
