"""Keyboard teleop: the pure key decoder and the terminal part over a real pty."""

from __future__ import annotations

import os
import termios

import pytest

from drivers.joystick import DISCONNECTED_INPUT
from drivers.keyboard import KeyboardState, TerminalKeyboard
from firmware_proto.errors import LinkError

UP, DOWN, RIGHT, LEFT = b"\x1b[A", b"\x1b[B", b"\x1b[C", b"\x1b[D"


@pytest.mark.parametrize(
    "keys, forward, turn",
    [
        (b"w", 1.0, 0.0),
        (b"s", -1.0, 0.0),
        (b"a", 0.0, 1.0),
        (b"d", 0.0, -1.0),
        (UP, 1.0, 0.0),
        (DOWN, -1.0, 0.0),
        (LEFT, 0.0, 1.0),
        (RIGHT, 0.0, -1.0),
        (b"\x1bOA", 1.0, 0.0),  # application cursor mode
        (b"\x1b[1;5D", 0.0, 1.0),  # Ctrl+Left still steers
        (b"W", 1.0, 0.0),  # caps lock
        (b"wa", 1.0, 1.0),
        (b"ws", -1.0, 0.0),
    ],
)
def test_motion_keys_set_targets(keys, forward, turn):
    state = KeyboardState()
    state.feed(keys, 10.0)
    snapshot = state.read(10.0)
    assert (snapshot.forward, snapshot.turn) == (forward, turn)


def test_arrow_split_across_reads_is_still_an_arrow():
    state = KeyboardState()
    for byte in UP:
        state.feed(bytes([byte]), 10.0)
    assert state.read(10.0).forward == 1.0


def test_unknown_escape_sequences_do_not_leak_keys():
    state = KeyboardState()
    state.feed(b"\x1b[2~" + b"\x1b[15;2~", 10.0)  # Insert, Shift+F5: ends in '~', no motion
    snapshot = state.read(10.0)
    assert (snapshot.forward, snapshot.turn, snapshot.buttons) == (0.0, 0.0, frozenset())
    state.feed(b"\x1bq", 10.0)  # Alt+q: the q still counts
    assert state.read(10.0).buttons == frozenset({"stop"})


def test_motion_decays_without_repeats_and_holds_with_them():
    state = KeyboardState(hold_s=0.3)
    state.feed(b"w", 0.0)
    assert state.read(0.3).forward == 1.0
    assert state.read(0.31).forward == 0.0
    for i in range(10):  # a held key auto-repeats every 33 ms
        state.feed(b"d", 1.0 + i * 0.033)
    assert state.read(1.0 + 9 * 0.033 + 0.25).turn == -1.0
    assert state.read(1.0 + 9 * 0.033 + 0.31).turn == 0.0


def test_decay_is_per_axis():
    state = KeyboardState(hold_s=0.3)
    state.feed(b"w", 0.0)
    state.feed(b"a", 0.2)
    snapshot = state.read(0.4)
    assert (snapshot.forward, snapshot.turn) == (0.0, 1.0)


def test_space_toggles_deadman_and_t_toggles_turbo():
    state = KeyboardState()
    assert not state.read(0.0).deadman
    state.feed(b" t", 0.0)
    assert state.read(0.0).deadman and state.read(0.0).turbo
    state.feed(b" ", 5.0)
    assert not state.read(5.0).deadman  # no decay on toggles: they are not motion
    assert state.read(5.0).turbo


def test_episode_keys_are_handed_out_once():
    state = KeyboardState()
    state.feed(b"nrq", 0.0)
    assert state.read(0.0).buttons == frozenset({"next", "rerecord", "stop"})
    assert state.read(0.0).buttons == frozenset()


def test_bad_hold_is_refused():
    with pytest.raises(ValueError, match="hold_s"):
        KeyboardState(hold_s=0.0)


class FakeClock:
    def __init__(self) -> None:
        self.now = 50.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def pty_pair():
    controller, terminal = os.openpty()
    yield controller, terminal
    for fd in (controller, terminal):
        try:
            os.close(fd)
        except OSError:
            pass


def test_terminal_reads_keys_and_restores_its_mode(pty_pair):
    controller, terminal = pty_pair
    before = termios.tcgetattr(terminal)
    clock = FakeClock()
    with TerminalKeyboard(terminal, clock=clock) as keyboard:
        lflags = termios.tcgetattr(terminal)[3]
        assert not lflags & termios.ICANON and not lflags & termios.ECHO
        assert lflags & termios.ISIG
        assert keyboard.read() == KeyboardState().read(0.0)  # nothing typed yet
        os.write(controller, b" " + UP + b"n")
        snapshot = keyboard.read()
        assert snapshot.deadman and snapshot.forward == 1.0
        assert snapshot.buttons == frozenset({"next"}) and snapshot.connected
        clock.now += 1.0
        assert keyboard.read().forward == 0.0
    assert termios.tcgetattr(terminal) == before
    assert keyboard.read() == DISCONNECTED_INPUT
    keyboard.close()


def test_terminal_hangup_reads_disconnected(pty_pair):
    controller, terminal = pty_pair
    keyboard = TerminalKeyboard(terminal, clock=FakeClock())
    os.write(controller, b" w")
    assert keyboard.read().deadman
    os.close(controller)  # the SSH session drops
    assert keyboard.read() == DISCONNECTED_INPUT
    assert keyboard.read() == DISCONNECTED_INPUT
    keyboard.close()


def test_not_a_terminal_is_a_clear_error():
    read_end, write_end = os.pipe()
    try:
        with pytest.raises(LinkError, match="not one: run in a terminal") as caught:
            TerminalKeyboard(read_end)
        assert "--input" not in str(caught.value)  # the front end adds the input that fits
    finally:
        os.close(read_end)
        os.close(write_end)
