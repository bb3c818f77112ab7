"""Gamepad input: the pure event state machine, recorded streams, and unplug/replug I/O."""

from __future__ import annotations

import errno
import json
from collections import namedtuple
from itertools import pairwise
from pathlib import Path

import pytest

from drivers import joystick as js
from drivers.joystick import (
    DISCONNECTED_INPUT,
    EV_ABS,
    EV_KEY,
    EV_SYN,
    SYN_DROPPED,
    SYN_REPORT,
    Gamepad,
    GamepadConfig,
    GamepadState,
    normalise_axis,
)
from firmware_proto.errors import LinkError

DATA = Path(__file__).resolve().parent.parent / "data"
XBOX_RANGES = {js.ABS_X: (-32768, 32767), js.ABS_Y: (-32768, 32767)}

AbsInfo = namedtuple("AbsInfo", "value min max")
Event = namedtuple("Event", "type code value")


def report(state: GamepadState, *events: tuple[int, int, int]) -> None:
    for event in events:
        state.feed(*event)
    state.feed(EV_SYN, SYN_REPORT, 0)


def press(code: int, value: int = 1) -> tuple[int, int, int]:
    return (EV_KEY, code, value)


def test_kernel_codes_match_evdev():
    ecodes = pytest.importorskip("evdev.ecodes")
    for name in (
        "EV_SYN",
        "EV_KEY",
        "EV_ABS",
        "SYN_REPORT",
        "SYN_DROPPED",
        "ABS_X",
        "ABS_Y",
        "ABS_RX",
        "ABS_RY",
        "BTN_SOUTH",
        "BTN_EAST",
        "BTN_NORTH",
        "BTN_WEST",
        "BTN_TL",
        "BTN_TR",
    ):
        assert getattr(js, name) == getattr(ecodes, name), name


def test_dead_zone_reads_zero_then_rescales_continuously():
    assert normalise_axis(1000, -32768, 32767, 0.1) == 0.0
    just_out = normalise_axis(3400, -32768, 32767, 0.1)
    assert 0.0 < just_out < 0.01
    assert normalise_axis(32767, -32768, 32767, 0.1) == 1.0
    assert normalise_axis(-32768, -32768, 32767, 0.1) == -1.0
    assert normalise_axis(0, 0, 255, 0.0) == -1.0
    assert normalise_axis(999, 0, 255, 0.0) == 1.0  # out-of-range values are clamped


def test_stick_up_is_forward_and_stick_right_turns_clockwise():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    report(state, (EV_ABS, js.ABS_Y, -32768), (EV_ABS, js.ABS_X, 32767))
    snapshot = state.read()
    assert snapshot.forward == 1.0
    assert snapshot.turn == -1.0


def test_inversion_flags_flip_the_axes():
    config = GamepadConfig(invert_forward=False, invert_turn=False)
    state = GamepadState(config, XBOX_RANGES)
    report(state, (EV_ABS, js.ABS_Y, -32768), (EV_ABS, js.ABS_X, 32767))
    assert (state.read().forward, state.read().turn) == (-1.0, 1.0)


def test_changes_apply_only_at_sync_report():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    state.feed(EV_ABS, js.ABS_Y, -32768)
    state.feed(EV_KEY, js.BTN_TL, 1)
    assert state.read().forward == 0.0 and not state.read().deadman
    state.feed(EV_SYN, SYN_REPORT, 0)
    assert state.read().forward == 1.0 and state.read().deadman


def test_deadman_and_turbo_follow_their_buttons():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    report(state, press(js.BTN_TL), press(js.BTN_TR))
    assert state.read().deadman and state.read().turbo
    report(state, press(js.BTN_TL, 0))
    assert not state.read().deadman and state.read().turbo


def test_no_turbo_button_means_never_turbo():
    state = GamepadState(GamepadConfig(turbo_button=None), XBOX_RANGES)
    report(state, press(js.BTN_TR))
    assert not state.read().turbo


def test_episode_buttons_are_edge_triggered_and_handed_out_once():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    report(state, press(js.BTN_SOUTH))
    report(state, press(js.BTN_SOUTH, 2))  # auto-repeat is not a new press
    assert state.read().buttons == frozenset({"next"})
    assert state.read().buttons == frozenset()
    report(state, press(js.BTN_SOUTH, 2))
    assert state.read().buttons == frozenset()
    report(state, press(js.BTN_SOUTH, 0))
    report(state, press(js.BTN_SOUTH), press(js.BTN_EAST), press(js.BTN_WEST))
    assert state.read().buttons == frozenset({"next", "stop", "rerecord"})


def test_sync_dropped_releases_deadman_until_resync():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    report(state, press(js.BTN_TL), (EV_ABS, js.ABS_Y, -32768))
    state.feed(EV_SYN, SYN_DROPPED, 0)
    report(state, press(js.BTN_SOUTH))  # lost in the overrun
    snapshot = state.read()
    assert state.needs_resync and not snapshot.deadman and snapshot.buttons == frozenset()
    state.resync([js.BTN_TL], {js.ABS_Y: 0})
    snapshot = state.read()
    assert not state.needs_resync and snapshot.deadman and snapshot.forward == 0.0


def test_disconnect_reports_stopped_and_released():
    state = GamepadState(GamepadConfig(), XBOX_RANGES)
    report(state, press(js.BTN_TL), (EV_ABS, js.ABS_Y, -32768))
    state.disconnect()
    assert state.read() == DISCONNECTED_INPUT
    assert DISCONNECTED_INPUT.forward == 0.0 and not DISCONNECTED_INPUT.deadman


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"dead_zone": 1.0}, "dead_zone"),
        ({"turn_axis": js.ABS_Y}, "turn_axis"),
        ({"turbo_button": js.BTN_TL}, "role"),
        ({"episode_buttons": {js.BTN_SOUTH: "jump"}}, "episode_buttons"),
    ],
)
def test_bad_config_is_refused_by_name(kwargs, field):
    with pytest.raises(ValueError, match=field):
        GamepadConfig(**kwargs)


def test_missing_axis_range_is_a_clear_error():
    with pytest.raises(ValueError, match="axis code 0"):
        GamepadState(GamepadConfig(), {js.ABS_Y: (-32768, 32767)})


def _config_from(header: dict) -> GamepadConfig:
    raw = dict(header["config"])
    if "episode_buttons" in raw:
        raw["episode_buttons"] = {int(k): v for k, v in raw["episode_buttons"].items()}
    return GamepadConfig(**raw)


@pytest.mark.parametrize("stream", sorted(DATA.glob("gamepad_*.jsonl")), ids=lambda p: p.stem)
def test_recorded_stream_replays_to_the_expected_snapshots(stream):
    lines = [json.loads(line) for line in stream.read_text().splitlines() if line.strip()]
    header, body = lines[0], lines[1:]
    ranges = {int(code): (low, high) for code, (low, high, _) in header["absinfo"].items()}
    initial = {int(code): value for code, (_, _, value) in header["absinfo"].items()}
    state = GamepadState(_config_from(header), ranges, initial)
    checked = 0
    for line in body:
        if "expect" in line:
            expected = dict(line["expect"])
            if "needs_resync" in expected:
                assert state.needs_resync == expected.pop("needs_resync")
            snapshot = state.read()
            for name, value in expected.items():
                actual = getattr(snapshot, name)
                if name == "buttons":
                    assert actual == frozenset(value), (checked, name)
                elif isinstance(value, float):
                    assert actual == pytest.approx(value, abs=1e-3), (checked, name)
                else:
                    assert actual == value, (checked, name)
            checked += 1
        elif "resync" in line:
            axes = {int(k): v for k, v in line["resync"]["axes"].items()}
            state.resync(line["resync"]["keys"], axes)
        else:
            state.feed(line["type"], line["code"], line["value"])
    assert checked >= 5


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class FakePad:
    """Stands in for evdev.InputDevice: queued events, or ENODEV once unplugged."""

    def __init__(self, path: str, name: str = "Fake X-Box pad") -> None:
        self.path = path
        self.name = name
        self.queue: list[Event] = []
        self.unplugged = False
        self.closed = False
        self.held_keys: list[int] = []

    def push(self, *events: tuple[int, int, int]) -> None:
        self.queue.extend(Event(*e) for e in events)
        self.queue.append(Event(EV_SYN, SYN_REPORT, 0))

    def read(self):
        if self.unplugged:
            raise OSError(errno.ENODEV, "No such device")
        if not self.queue:
            raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
        events, self.queue = self.queue, []
        return iter(events)

    def absinfo(self, axis_num: int) -> AbsInfo:
        return AbsInfo(0, -32768, 32767)

    def active_keys(self) -> list[int]:
        return list(self.held_keys)

    def capabilities(self, absinfo: bool = True) -> dict[int, list[int]]:
        return {EV_ABS: [js.ABS_X, js.ABS_Y], EV_KEY: [js.BTN_TL, js.BTN_SOUTH]}

    def close(self) -> None:
        self.closed = True


class FakeInputDir:
    """A /dev/input whose gamepad can be pulled out and plugged back in."""

    def __init__(self) -> None:
        self.present: dict[str, FakePad] = {}
        self.opens = 0

    def plug(self, path: str, name: str = "Fake X-Box pad") -> FakePad:
        pad = FakePad(path, name)
        self.present[path] = pad
        return pad

    def unplug(self, path: str) -> None:
        self.present.pop(path).unplugged = True

    def open(self, path: str) -> FakePad:
        self.opens += 1
        if path not in self.present:
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", path)
        return self.present[path]

    def list(self) -> list[str]:
        return sorted(self.present)


def make_gamepad(inputs: FakeInputDir, clock: FakeClock, device: str | None) -> Gamepad:
    return Gamepad(
        device=device,
        open_device=inputs.open,
        list_devices=inputs.list,
        clock=clock,
        reopen_initial_s=0.5,
        reopen_max_s=2.0,
    )


def test_unplug_stops_and_replug_recovers():
    inputs, clock = FakeInputDir(), FakeClock()
    pad = inputs.plug("/dev/input/by-id/fake-event-joystick")
    gamepad = make_gamepad(inputs, clock, "/dev/input/by-id/fake-event-joystick")
    pad.push(press(js.BTN_TL), (EV_ABS, js.ABS_Y, -32768))
    moving = gamepad.read()
    assert moving.deadman and moving.forward == 1.0 and moving.connected

    inputs.unplug(pad.path)
    gone = gamepad.read()
    assert gone == DISCONNECTED_INPUT
    assert pad.closed and not gamepad.connected and gamepad.disconnects == 1

    opens_before = inputs.opens
    clock.now += 0.4  # before the first back-off expires: no reopen attempt
    assert gamepad.read() == DISCONNECTED_INPUT
    assert inputs.opens == opens_before
    clock.now += 0.2
    assert gamepad.read() == DISCONNECTED_INPUT  # tried, still absent
    assert inputs.opens == opens_before + 1

    new_pad = inputs.plug(pad.path)
    new_pad.held_keys = [js.BTN_TL]  # the operator kept holding the deadman while replugging
    clock.now += 1.0  # back-off doubled to 1.0 s
    back = gamepad.read()
    assert back.connected and gamepad.reopens == 1
    assert not back.deadman  # a held deadman is not trusted after a replug: press it again
    new_pad.push(press(js.BTN_TL, 0))
    new_pad.push(press(js.BTN_TL))
    assert gamepad.read().deadman


def test_back_off_grows_to_its_ceiling():
    inputs, clock = FakeInputDir(), FakeClock()
    pad = inputs.plug("/dev/input/event7")
    gamepad = make_gamepad(inputs, clock, "/dev/input/event7")
    inputs.unplug(pad.path)
    gamepad.read()
    attempts = []
    for _ in range(64):
        clock.now += 0.125  # exact in binary, so the schedule compares exactly
        before = inputs.opens
        gamepad.read()
        if inputs.opens > before:
            attempts.append(clock.now - 100.0)
    gaps = [b - a for a, b in pairwise(attempts)]
    assert attempts[0] == 0.5
    assert gaps[:3] == [1.0, 2.0, 2.0]
    assert set(gaps) <= {1.0, 2.0}


def test_found_by_name_and_found_again_under_a_new_event_number():
    inputs, clock = FakeInputDir(), FakeClock()
    inputs.plug("/dev/input/event3", "AT Translated Set 2 keyboard")
    pad = inputs.plug("/dev/input/event5", "Logitech Gamepad F310")
    gamepad = make_gamepad(inputs, clock, "f310")
    assert gamepad.device_path == "/dev/input/event5"
    inputs.unplug(pad.path)
    gamepad.read()
    inputs.plug("/dev/input/event9", "Logitech Gamepad F310")
    clock.now += 0.5
    assert gamepad.read().connected
    assert gamepad.device_path == "/dev/input/event9"


def test_no_device_given_picks_the_first_with_sticks_and_deadman():
    inputs, clock = FakeInputDir(), FakeClock()
    pad = inputs.plug("/dev/input/event2")
    gamepad = make_gamepad(inputs, clock, None)
    assert gamepad.device_path == pad.path


def test_missing_device_names_the_path_and_what_to_do():
    inputs, clock = FakeInputDir(), FakeClock()
    with pytest.raises(LinkError) as caught:
        make_gamepad(inputs, clock, "/dev/input/by-id/usb-pad-event-joystick")
    message = str(caught.value)
    assert "/dev/input/by-id/usb-pad-event-joystick" in message
    assert "plug it in" in message
    assert "--input" not in message  # which other input fits is the front end's to say (scoutd.cli)


def test_missing_named_device_lists_what_was_found():
    inputs, clock = FakeInputDir(), FakeClock()
    inputs.plug("/dev/input/event3", "AT Translated Set 2 keyboard")
    with pytest.raises(LinkError, match="event3 .AT Translated"):
        make_gamepad(inputs, clock, "xbox")


def test_closed_gamepad_reads_disconnected():
    inputs, clock = FakeInputDir(), FakeClock()
    pad = inputs.plug("/dev/input/event2")
    with make_gamepad(inputs, clock, pad.path) as gamepad:
        pad.push(press(js.BTN_TL))
        assert gamepad.read().deadman
    assert pad.closed and gamepad.read() == DISCONNECTED_INPUT
    gamepad.close()


def test_the_button_names_a_configuration_may_use_are_the_kernels_codes():
    """[teleop] deadman_button names a button; the table must agree with evdev's own."""
    from evdev import ecodes

    assert js.BUTTON_CODES  # every name below is checked against the kernel's table
    for name, code in js.BUTTON_CODES.items():
        assert ecodes.ecodes[name] == code, name
