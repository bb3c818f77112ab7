"""Keyboard teleoperation from a terminal, so a robot can be driven over SSH.

Owns: the pure key decoder (`KeyboardState`: bytes, including arrow escape sequences, to a
`JoystickInput`) and the terminal I/O (`TerminalKeyboard`: cbreak mode on a tty, non-blocking
polls, the terminal restored on close). Must never: decide wheel speeds, talk to the robot,
block the caller, or leave the terminal in cbreak mode after `close`.

The keys are in ``KEY_HELP``, which the front end shows when keyboard teleop starts.

A terminal sends no key-up events, only a key's first press and then its auto-repeats. So a
motion key sets a target (full deflection) that holds for ``hold_s`` (default 0.3 s) after the
last press or repeat and then drops to zero: releasing the key stops the robot within
``hold_s``. That decay, not the space bar, is what stops the robot when the operator lets go,
which is why the deadman is a toggle here. Two caveats: a terminal repeats only the last key
held, so w+a together turns on the spot once the w repeats stop; and a terminal's first
auto-repeat can come later than ``hold_s`` (often 250-600 ms), so a held key may stutter once
at the start unless ``hold_s`` is raised. Ctrl-C still interrupts: ISIG stays on.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import time
from collections.abc import Callable

from drivers.joystick import DISCONNECTED_INPUT, JoystickInput
from firmware_proto.errors import LinkError

#: The keys, as shown on screen when keyboard teleop starts.
KEY_HELP = """keyboard teleop keys:
  w / Up      forward        s / Down    backward
  a / Left    turn left      d / Right   turn right
  space       deadman on/off (toggle; the robot moves only while it is on)
  t           turbo on/off (toggle)
  n           next episode   r           re-record this episode
  q           stop the session           Ctrl-C  stop now"""

ESC = 0x1B
_MAX_ESCAPE_LEN = 16
_MAX_READS_PER_POLL = 16

# key -> (axis, deflection); the arrow letters are the final bytes of ESC [ A .. ESC [ D.
_MOTION_KEYS = {
    ord("w"): ("forward", 1.0),
    ord("s"): ("forward", -1.0),
    ord("a"): ("turn", 1.0),
    ord("d"): ("turn", -1.0),
}
_ARROWS = {
    ord("A"): ("forward", 1.0),
    ord("B"): ("forward", -1.0),
    ord("D"): ("turn", 1.0),
    ord("C"): ("turn", -1.0),
}
_EPISODE_KEYS = {ord("n"): "next", ord("r"): "rerecord", ord("q"): "stop"}


class KeyboardState:
    """Pure key decoder: feed terminal bytes with their arrival time, read snapshots."""

    def __init__(self, hold_s: float = 0.3) -> None:
        if not (isinstance(hold_s, (int, float)) and 0.0 < hold_s < 5.0):
            raise ValueError(f"keyboard hold_s must be between 0 and 5 seconds, got {hold_s!r}")
        self.hold_s = float(hold_s)
        self._targets = {"forward": 0.0, "turn": 0.0}
        self._last_key_s = {"forward": -float("inf"), "turn": -float("inf")}
        self._deadman = False
        self._turbo = False
        self._presses: set[str] = set()
        self._escape = bytearray()
        self._connected = True

    @property
    def connected(self) -> bool:
        return self._connected

    def feed(self, data: bytes, now_s: float) -> None:
        for byte in data:
            if self._escape:
                self._feed_escape(byte, now_s)
            elif byte == ESC:
                self._escape.append(byte)
            else:
                self._feed_plain(byte, now_s)

    def _feed_escape(self, byte: int, now_s: float) -> None:
        sequence = self._escape
        if len(sequence) == 1:
            if byte in (ord("["), ord("O")):
                sequence.append(byte)
            elif byte == ESC:
                pass  # ESC ESC: the first was a lone Escape key press
            else:
                sequence.clear()  # Alt+key or a lone Escape: drop the ESC, keep the key
                self._feed_plain(byte, now_s)
            return
        if 0x40 <= byte <= 0x7E:
            sequence.clear()
            if byte in _ARROWS:
                self._move(*_ARROWS[byte], now_s)
        elif 0x20 <= byte <= 0x3F and len(sequence) < _MAX_ESCAPE_LEN:
            sequence.append(byte)  # parameters like "1;5" of a modified arrow
        else:
            sequence.clear()  # not a sequence we know; resynchronise on the next byte

    def _feed_plain(self, byte: int, now_s: float) -> None:
        key = byte | 0x20 if ord("A") <= byte <= ord("Z") else byte  # caps lock
        if key in _MOTION_KEYS:
            self._move(*_MOTION_KEYS[key], now_s)
        elif key == ord(" "):
            self._deadman = not self._deadman
        elif key == ord("t"):
            self._turbo = not self._turbo
        elif key in _EPISODE_KEYS:
            self._presses.add(_EPISODE_KEYS[key])

    def _move(self, axis: str, deflection: float, now_s: float) -> None:
        self._targets[axis] = deflection
        self._last_key_s[axis] = now_s

    def disconnect(self) -> None:
        self._connected = False

    def read(self, now_s: float) -> JoystickInput:
        """The snapshot at ``now_s``; episode presses are handed out once and then cleared."""
        if not self._connected:
            return DISCONNECTED_INPUT
        presses = frozenset(self._presses)
        self._presses.clear()
        return JoystickInput(
            forward=self._axis("forward", now_s),
            turn=self._axis("turn", now_s),
            deadman=self._deadman,
            turbo=self._turbo,
            buttons=presses,
            connected=True,
        )

    def _axis(self, axis: str, now_s: float) -> float:
        if now_s - self._last_key_s[axis] > self.hold_s:
            self._targets[axis] = 0.0
        return self._targets[axis]


class TerminalKeyboard:
    """Keys from a terminal in cbreak mode, polled without blocking once per control tick.

    The terminal's previous mode is restored by `close` (also on context exit). If the
    terminal goes away (EOF, or EIO when an SSH session drops) the source reports
    `DISCONNECTED_INPUT` from then on.

    Raises `LinkError` from the constructor if ``fd`` is not a terminal. Its message says what
    is wrong with the terminal only: which other input fits is the front end's to say.
    """

    def __init__(
        self,
        fd: int | None = None,
        *,
        hold_s: float = 0.3,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._fd = sys.stdin.fileno() if fd is None else fd
        if not os.isatty(self._fd):
            raise LinkError(
                f"keyboard input needs a terminal, but file descriptor {self._fd} is not one: "
                "run in a terminal (ssh -t for remote sessions)"
            )
        self._state = KeyboardState(hold_s)
        self._clock = clock
        self._saved_mode = termios.tcgetattr(self._fd)
        self._restored = False
        mode = termios.tcgetattr(self._fd)
        mode[3] &= ~(termios.ECHO | termios.ICANON)  # lflags; ISIG kept so Ctrl-C works
        mode[6][termios.VMIN] = 1
        mode[6][termios.VTIME] = 0
        termios.tcsetattr(self._fd, termios.TCSADRAIN, mode)

    def read(self) -> JoystickInput:
        """Consume the bytes waiting (up to 4 KiB a call) and return the current snapshot."""
        now_s = self._clock()
        # Bounded, so a flood of input (a pasted file) cannot stall the control tick.
        for _ in range(_MAX_READS_PER_POLL):
            if self._restored or not self._state.connected:
                break
            try:
                ready, _, _ = select.select([self._fd], [], [], 0.0)
                if not ready:
                    break
                data = os.read(self._fd, 256)
            except OSError:
                self._state.disconnect()
                break
            if not data:
                self._state.disconnect()
                break
            self._state.feed(data, now_s)
        if self._restored:
            return DISCONNECTED_INPUT
        return self._state.read(now_s)

    def close(self) -> None:
        """Restore the terminal's previous mode; idempotent, safe if the terminal is gone."""
        if self._restored:
            return
        self._restored = True
        try:
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved_mode)
        except (termios.error, OSError):
            pass  # the terminal is already gone; there is no mode left to restore

    def __enter__(self) -> TerminalKeyboard:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
