"""The emulated Scout served on a pseudo-terminal, in real time, at a stable path.

Owns: the pty pair (both ends raw before a byte is written), the symlink that gives the slave
a stable name (``/tmp/scout`` by default, like the udev ``/dev/scout``), pacing reply bytes at
the baud rate (10 bits per byte), surviving the host closing and reopening the port, simulated
unplug/replug, and the ``scoutctl emulator`` entry point (``main``). Must never: import
``drivers`` or ``scoutd``, or run on anything but real (monotonic) time.

One emulator per link. The path is claimed through a lock file beside it, ``<link>.lock``,
held with ``flock`` for the emulator's whole life (across simulated unplugs) and holding
"<pid> <pty>" of the owner. The kernel drops the lock when the owner dies however it dies, so
a held lock means a live owner: a second emulator refuses the path. With the lock free, an
existing link is stale, and replaced, when it dangles (a pty's node vanishes once no process
holds its master) or points at the pty the last owner recorded (that number may since belong
to someone else's terminal). A link to a live pty that no emulator recorded belongs to some
other program and is refused. The link is removed on exit only while it points at our own
pty, and the lock file is unlinked while still locked, so a waiting claimant re-checks it.

The server keeps its own descriptor of the slave open for the pty's whole life: then the
master never reports EIO when the host closes the port, the raw settings persist across the
host's reopen, and the next open is served like the first. An EIO that does occur (another
pty implementation) is waited out, never fatal.
"""

from __future__ import annotations

import argparse
import errno
import fcntl
import os
import queue
import select
import signal
import sys
import tempfile
import termios
import threading
import time
import tty
from collections import deque
from pathlib import Path

from sim_backend.clock import MonotonicClock
from sim_backend.controller import ControllerConfig, ScoutController, build_controller

BITS_PER_BYTE = 10
SCOUT_BAUD_RATES = (4800, 9600, 19200, 38400)
DEFAULT_BAUD = 38400
DEFAULT_LINK = "/tmp/scout"
DEFAULT_WORLD = "straight-wall"
#: Longest the loop sleeps, so physics and the watchdog run even when the host is silent.
_TICK_S = 0.005
_TERMIOS_SPEED = {4800: termios.B4800, 9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400}


class EmulatorError(RuntimeError):
    """The emulator cannot serve (link path taken by a non-link, pty unavailable, bad option)."""


def _raw_pty(baud: int) -> tuple[int, int, str]:
    master, slave = os.openpty()
    for fd in (master, slave):
        tty.setraw(fd, termios.TCSANOW)
    attrs = termios.tcgetattr(slave)
    attrs[4] = attrs[5] = _TERMIOS_SPEED.get(baud, termios.B38400)
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


LOCK_SUFFIX = ".lock"


class LinkClaim:
    """The right to publish ``link_path``: ``<link>.lock`` locked (see the module docstring).

    ``LinkClaim(path)`` raises ``EmulatorError`` naming the owner if another live process
    serves the path, or if the link points at a live pty no emulator recorded; it never
    touches the link itself. ``record(pty)`` notes the pty we publish; ``release()`` ends the
    claim (idempotent).
    """

    def __init__(self, link_path: Path) -> None:
        self.link_path = link_path
        self.lock_path = link_path.with_name(link_path.name + LOCK_SUFFIX)
        link_path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = None
        previous = self._lock()
        try:
            self._check_link(previous)
        except BaseException:
            self.release()
            raise

    def _lock(self) -> str:
        """Lock the file at ``lock_path``; returns what the last owner recorded in it."""
        while True:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.pread(fd, 200, 0).decode(errors="replace").split()
                os.close(fd)
                who = f"process {owner[0]}" if owner else "another process"
                raise EmulatorError(
                    f"{self.link_path} is served by another emulator ({who}, see {self.lock_path}); "
                    "stop it or pass --link another path"
                ) from None
            except BaseException:
                os.close(fd)
                raise
            try:
                same_file = os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same_file = False
            if same_file:
                self._fd = fd
                return os.pread(fd, 200, 0).decode(errors="replace")
            os.close(fd)  # the owner unlinked it as we locked; claim the new file

    def _check_link(self, previous: str) -> None:
        if not os.path.lexists(self.link_path):
            return
        if not self.link_path.is_symlink():
            raise EmulatorError(f"{self.link_path} exists and is not a symlink; remove it or pass --link another path")
        target = os.readlink(self.link_path)
        recorded = previous.split()[1:2]
        if not os.path.exists(self.link_path) or recorded == [target]:
            return  # dangling, or left by an emulator that is gone: stale
        raise EmulatorError(
            f"{self.link_path} points to {target}, which another program holds open (not an emulator "
            f"of ours); stop that program, remove {self.link_path} if it is stale, or pass --link another path"
        )

    def record(self, pty_name: str) -> None:
        if self._fd is not None:
            line = f"{os.getpid()} {pty_name}\n".encode()
            os.ftruncate(self._fd, 0)
            os.pwrite(self._fd, line, 0)

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        try:
            # Unlinked while locked: a claimant blocked on the old file sees it gone and retries.
            if os.stat(self.lock_path).st_ino == os.fstat(fd).st_ino:
                os.unlink(self.lock_path)
        except OSError:
            pass
        finally:
            os.close(fd)


def _publish_link(link_path: Path, target: str) -> None:
    """Point ``link_path`` at ``target`` atomically; the caller holds the path's claim."""
    if os.path.lexists(link_path) and not link_path.is_symlink():
        raise EmulatorError(f"{link_path} exists and is not a symlink; remove it or pass --link another path")
    link_path.parent.mkdir(parents=True, exist_ok=True)
    temp = link_path.with_name(f".{link_path.name}.{os.getpid()}.{threading.get_ident()}")
    if temp.is_symlink():
        temp.unlink()
    os.symlink(target, temp)
    os.replace(temp, link_path)


def _remove_link(link_path: Path, target: str) -> None:
    """Remove ``link_path`` if it still points at our slave (a newer emulator may own it)."""
    try:
        if link_path.is_symlink() and os.readlink(link_path) == target:
            link_path.unlink()
    except OSError:
        pass


class PublishedPty:
    """A raw pseudo-terminal whose slave end is published as a symlink at ``link_path``: the
    end a host program opens as its serial port. ``open()`` and ``close()`` may repeat (an
    unplug and a replug); ``close()`` removes the link only while it still points at our slave.
    The first ``open()`` claims the path (``LinkClaim``); ``release()`` closes and gives it up.
    """

    def __init__(self, link_path: str | os.PathLike, baud: int) -> None:
        self.link_path = Path(link_path)
        self.baud = baud
        self.master: int | None = None
        self._slave: int | None = None
        self.slave_name = ""
        self._claim: LinkClaim | None = None

    @property
    def is_open(self) -> bool:
        return self.master is not None

    def open(self) -> int:
        """Create the pty and publish the link; returns the master descriptor.

        Raises ``EmulatorError`` naming what failed (no pty available, link path taken); a
        failed first open leaves the path unclaimed."""
        first = self._claim is None
        if self._claim is None:
            try:
                self._claim = LinkClaim(self.link_path)
            except OSError as exc:
                raise EmulatorError(f"cannot claim the link {self.link_path}: {exc}") from exc
        claim = self._claim
        step = "open a pseudo-terminal"
        try:
            self.master, self._slave, self.slave_name = _raw_pty(self.baud)
            step = f"create the link {self.link_path}"
            claim.record(self.slave_name)
            _publish_link(self.link_path, self.slave_name)
        except (OSError, EmulatorError) as exc:
            self._close_fds()
            if first:
                claim.release()
                self._claim = None
            if isinstance(exc, EmulatorError):
                raise
            raise EmulatorError(f"cannot {step}: {exc}") from exc
        return self.master

    def close(self) -> None:
        if self.master is not None:
            _remove_link(self.link_path, self.slave_name)
        self._close_fds()

    def release(self) -> None:
        """Close, remove our link, and give up the claim on the path. Idempotent."""
        self.close()
        if self._claim is not None:
            self._claim.release()
            self._claim = None

    def _close_fds(self) -> None:
        for fd in (self.master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = None


class PtyEmulator:
    """One controller served on a pty. ``serve(stop)`` runs the loop in the calling thread.

    ``close_link()`` / ``restore_link()`` may be called from any thread: they are carried out
    by the serving loop between two reads, so descriptors are never closed under its feet.
    Every controller call happens under ``lock``; hold it to read the robot consistently.
    """

    def __init__(
        self,
        controller: ScoutController,
        link_path: str | os.PathLike,
        *,
        baud: int = DEFAULT_BAUD,
        pacing: bool = True,
    ) -> None:
        if baud not in SCOUT_BAUD_RATES:
            raise EmulatorError(f"baud {baud} is not a Scout rate; use one of {', '.join(map(str, SCOUT_BAUD_RATES))}")
        self.controller = controller
        self.link_path = Path(link_path)
        self.baud = baud
        self.byte_time_s = BITS_PER_BYTE / baud if pacing else 0.0
        self.lock = threading.RLock()
        self.clock = controller.clock
        self._pty = PublishedPty(self.link_path, baud)
        self._outgoing: deque[tuple[float, int]] = deque()
        self._line_free_s = 0.0
        #: Host bytes still "on the wire" towards the controller: (arrival time, bytes).
        self._incoming: deque[tuple[float, bytes]] = deque()
        self._rx_line_free_s = 0.0
        self._requests: queue.Queue[tuple[str, threading.Event]] = queue.Queue()
        self.eio_count = 0
        self.unplugs = 0

    @property
    def slave_name(self) -> str:
        return self._pty.slave_name

    @property
    def _master(self) -> int | None:
        return self._pty.master

    @property
    def plugged_in(self) -> bool:
        return self._pty.is_open

    # ------------------------------------------------------------------ pty life-cycle

    def open_link(self) -> None:
        """Create the pty and publish the link. Raises ``EmulatorError`` if it cannot."""
        self._pty.open()

    def _unplug(self) -> None:
        self._pty.close()
        self._outgoing.clear()
        self._incoming.clear()
        with self.lock:
            self.controller.reset_link()
        self.unplugs += 1

    def shutdown(self) -> None:
        self._pty.release()

    def close_link(self, timeout_s: float = 5.0) -> None:
        """Unplug: close the pty and remove the link; the host's port gets EIO/hang-up."""
        self._request("close", timeout_s)

    def restore_link(self, timeout_s: float = 5.0) -> None:
        """Replug: a new pty, the link re-pointed at it; the host must reopen the path."""
        self._request("restore", timeout_s)

    def _request(self, action: str, timeout_s: float) -> None:
        done = threading.Event()
        self._requests.put((action, done))
        if not done.wait(timeout_s):
            raise EmulatorError(f"the serving loop did not carry out {action!r} within {timeout_s} s; is it running?")

    def _handle_requests(self) -> None:
        while True:
            try:
                action, done = self._requests.get_nowait()
            except queue.Empty:
                return
            if action == "close" and self._master is not None:
                self._unplug()
            elif action == "restore" and self._master is None:
                self.open_link()
            done.set()

    # ------------------------------------------------------------------ the loop

    def serve(self, stop: threading.Event) -> None:
        """Serve until ``stop`` is set. The link must be open (``open_link``)."""
        while not stop.is_set():
            self._handle_requests()
            master = self._master
            wait_s = self._wait_s()
            if master is None:
                time.sleep(wait_s)
                with self.lock:
                    self.controller.poll()  # the robot keeps living while unplugged
                continue
            try:
                readable, _, _ = select.select([master], [], [], wait_s)
            except (OSError, ValueError):
                continue
            data = self._read(master) if readable else b""
            if data:
                # The host's bytes reach the controller only after their wire time, as on a
                # real 38400-baud line (a pty would deliver them at once).
                arrival = max(self.clock.now(), self._rx_line_free_s) + len(data) * self.byte_time_s
                self._rx_line_free_s = arrival
                self._incoming.append((arrival, data))
            arrived = self._take_arrived()
            with self.lock:
                reply = self.controller.receive(arrived) if arrived else self.controller.poll()
            self._queue(reply)
            self._flush(master)

    def _take_arrived(self) -> bytes:
        now = self.clock.now()
        out = bytearray()
        while self._incoming and self._incoming[0][0] <= now:
            out += self._incoming.popleft()[1]
        return bytes(out)

    def _wait_s(self) -> float:
        wait = _TICK_S
        for line in (self._outgoing, self._incoming):
            if line:
                wait = min(wait, max(0.0, line[0][0] - self.clock.now()))
        return wait

    def _read(self, master: int) -> bytes:
        try:
            return os.read(master, 4096)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            # No slave descriptor open right now (host closed it): wait for the next open.
            self.eio_count += 1
            time.sleep(_TICK_S)
            return b""

    def _queue(self, reply: bytes) -> None:
        if not reply:
            return
        t = max(self.clock.now(), self._line_free_s)
        for byte in reply:
            t += self.byte_time_s
            self._outgoing.append((t, byte))
        self._line_free_s = t

    def _flush(self, master: int) -> None:
        now = self.clock.now()
        due = bytearray()
        while self._outgoing and self._outgoing[0][0] <= now:
            due.append(self._outgoing.popleft()[1])
        if not due:
            return
        try:
            written = os.write(master, bytes(due))
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self.eio_count += 1
            return  # nobody there: the bytes are lost, as on a real line
        for byte in reversed(due[written:]):  # the pty buffer is full: retry the rest later
            self._outgoing.appendleft((now, byte))


class EmulatorThread:
    """The pty emulator in a background thread, for tests and in-process tools.

    ``with EmulatorThread(world="straight-wall", seed=1) as emu:`` opens ``emu.link_path``
    (a fresh temporary path unless given); ``emu.controller``, ``emu.robot``, ``emu.lock``
    reach the emulated robot; ``close_link()`` / ``restore_link()`` unplug and replug. An
    exception in the serving thread is re-raised by ``stop()``.
    """

    def __init__(
        self,
        world: str = DEFAULT_WORLD,
        link_path: str | os.PathLike | None = None,
        *,
        baud: int = DEFAULT_BAUD,
        seed: int = 0,
        pacing: bool = True,
        sonar_noise_in: float = 0.0,
        slip: float = 0.0,
        config: ControllerConfig | None = None,
    ) -> None:
        self._tempdir = None
        if link_path is None:
            self._tempdir = tempfile.TemporaryDirectory(prefix="scout-emulator-")
            link_path = Path(self._tempdir.name) / "scout"
        controller = build_controller(
            world, clock=MonotonicClock(), seed=seed, sonar_noise_in=sonar_noise_in, slip=slip, config=config
        )
        self.server = PtyEmulator(controller, link_path, baud=baud, pacing=pacing)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def link_path(self) -> str:
        return str(self.server.link_path)

    @property
    def controller(self) -> ScoutController:
        return self.server.controller

    @property
    def robot(self):
        return self.server.controller.robot

    @property
    def lock(self) -> threading.RLock:
        return self.server.lock

    def start(self) -> EmulatorThread:
        self.server.open_link()
        self._thread = threading.Thread(target=self._run, name="scout-emulator", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            self.server.serve(self._stop)
        except BaseException as exc:  # kept for stop(), never silent
            self.error = exc

    def close_link(self) -> None:
        self.server.close_link()

    def restore_link(self) -> None:
        self.server.restore_link()

    def stop(self) -> None:
        """Stop serving, remove the link, and re-raise an error the serving thread hit."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.server.shutdown()
        if self._tempdir is not None:
            self._tempdir.cleanup()
            self._tempdir = None
        if self.error is not None:
            raise EmulatorError(f"the emulator thread failed: {self.error!r}") from self.error

    def __enter__(self) -> EmulatorThread:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.stop()


def run_emulator(
    world: str,
    link_path: str | os.PathLike,
    baud: int = DEFAULT_BAUD,
    seed: int = 0,
    *,
    stop: threading.Event | None = None,
    pacing: bool = True,
    sonar_noise_in: float = 0.0,
    slip: float = 0.0,
    config: ControllerConfig | None = None,
    out=sys.stdout,
) -> None:
    """Serve the emulated Scout at ``link_path`` until ``stop`` is set, SIGINT or SIGTERM.

    Signal handlers are installed only when called from the main thread without a ``stop``.
    Raises ``EmulatorError`` (or ``ValueError`` for an unknown world) before serving if the
    emulator cannot start.
    """
    controller = build_controller(
        world, clock=MonotonicClock(), seed=seed, sonar_noise_in=sonar_noise_in, slip=slip, config=config
    )
    server = PtyEmulator(controller, link_path, baud=baud, pacing=pacing)
    stop = stop or threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, lambda *_: stop.set())
    server.open_link()
    try:
        print(
            f"emulator: world={world}, connect to {server.link_path} ({baud} 8N1) -> {server.slave_name}",
            file=out,
            flush=True,
        )
        server.serve(stop)
    finally:
        server.shutdown()
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        print("emulator: stopped", file=out, flush=True)


def _seed(text: str) -> int:
    """--seed: a whole number, 0 or more (the emulator's random generators take no other)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number, 0 or more, got {text!r}")
    return value


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scoutctl emulator",
        description="Serve an emulated Nomad Super Scout on a pseudo-terminal, in real time.",
        epilog="example: scoutctl emulator --world hallway --link /tmp/scout --seed 3\n"
        "then point the runtime at /tmp/scout (38400 8N1); Ctrl-C stops it.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--world", default=DEFAULT_WORLD, help="shipped world name or a world map file (default %(default)s)"
    )
    parser.add_argument(
        "--link", default=DEFAULT_LINK, help="stable path to publish for the port (default %(default)s)"
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=DEFAULT_BAUD,
        choices=SCOUT_BAUD_RATES,
        help="line speed used to pace replies (default %(default)s)",
    )
    parser.add_argument("--seed", type=_seed, default=0, help="seed of the simulated noise (default %(default)s)")
    parser.add_argument(
        "--sonar-noise", type=float, default=0.0, metavar="INCHES", help="sonar noise standard deviation"
    )
    parser.add_argument(
        "--slip", type=float, default=0.0, metavar="SIGMA", help="relative wheel-slip standard deviation"
    )
    parser.add_argument(
        "--watchdog",
        type=int,
        default=0,
        metavar="SECONDS",
        help="CONF_TM value at power-on (default 0 = off, the host sets it)",
    )
    parser.add_argument("--no-pacing", action="store_true", help="send replies at once instead of at the baud rate")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``scoutctl emulator``: returns the process exit code."""
    args = _parser().parse_args(argv)
    try:
        config = ControllerConfig(power_on_watchdog_s=args.watchdog)
        run_emulator(
            args.world,
            args.link,
            args.baud,
            args.seed,
            pacing=not args.no_pacing,
            sonar_noise_in=args.sonar_noise,
            slip=args.slip,
            config=config,
        )
    except (EmulatorError, ValueError) as exc:
        print(f"scoutctl emulator: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
