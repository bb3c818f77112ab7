"""Gamepad teleoperation input through Linux evdev, with a deadman button.

Owns: the input snapshot every teleop source produces (`JoystickInput`), the gamepad layout
(`GamepadConfig`), the pure event-to-snapshot state machine (`GamepadState`) and the device
I/O with unplug detection and reopening (`Gamepad`). Must never: decide wheel speeds, talk to
the robot, or block the caller (reads are non-blocking and polled once per control tick).

Default layout (a common Xbox / Logitech-in-XInput-mode pad, kernel gamepad codes):

    left stick up/down   ABS_Y   forward (the kernel reports up as negative, so it is inverted)
    left stick left/right ABS_X  turn (right is positive on the wire; turn + is CCW, so inverted);
                                 set ``turn_axis=ABS_RX`` to steer with the right stick instead
    left shoulder        BTN_TL  deadman: the robot moves only while it is held
    right shoulder       BTN_TR  turbo
    A (south)            BTN_SOUTH  "next"      finish this episode, start the next
    X (west)             BTN_WEST   "rerecord"  discard this episode and record it again
    B (east)             BTN_EAST   "stop"      end the demonstration session

Some drivers (older xpad) report the top "Y" button as BTN_WEST; check with ``evtest`` and
override ``episode_buttons`` if the layout differs. Codes are the kernel's
input-event-codes.h numbers, fixed ABI, so this module imports evdev only when opening a device.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

from firmware_proto.errors import LinkError

# Kernel event types and codes (linux/input-event-codes.h).
EV_SYN = 0x00
EV_KEY = 0x01
EV_ABS = 0x03
SYN_REPORT = 0
SYN_DROPPED = 3
ABS_X = 0x00
ABS_Y = 0x01
ABS_RX = 0x03
ABS_RY = 0x04
BTN_SOUTH = 0x130
BTN_EAST = 0x131
BTN_NORTH = 0x133
BTN_WEST = 0x134
BTN_TL = 0x136
BTN_TR = 0x137

#: The gamepad buttons by their evdev names (linux/input-event-codes.h), for configuration
#: files: the letter aliases are the same codes as the compass names.
BUTTON_CODES: dict[str, int] = {
    "BTN_SOUTH": BTN_SOUTH,
    "BTN_A": BTN_SOUTH,
    "BTN_EAST": BTN_EAST,
    "BTN_B": BTN_EAST,
    "BTN_C": 0x132,
    "BTN_NORTH": BTN_NORTH,
    "BTN_X": BTN_NORTH,
    "BTN_WEST": BTN_WEST,
    "BTN_Y": BTN_WEST,
    "BTN_Z": 0x135,
    "BTN_TL": BTN_TL,
    "BTN_TR": BTN_TR,
    "BTN_TL2": 0x138,
    "BTN_TR2": 0x139,
    "BTN_SELECT": 0x13A,
    "BTN_START": 0x13B,
    "BTN_MODE": 0x13C,
    "BTN_THUMBL": 0x13D,
    "BTN_THUMBR": 0x13E,
}

EPISODE_BUTTONS = frozenset({"next", "rerecord", "stop"})

KEY_RELEASED = 0
KEY_PRESSED = 1


@dataclass(frozen=True)
class JoystickInput:
    """One teleop reading: sticks in -1..1 (forward +, turn + = CCW), held buttons, presses.

    ``buttons`` holds the episode-control presses ("next", "rerecord", "stop") since the
    previous read, each at most once; ``connected`` is False while the input device is gone.
    """

    forward: float
    turn: float
    deadman: bool
    turbo: bool
    buttons: frozenset[str]
    connected: bool


#: What a source reports while its device is gone: sticks centred, deadman released.
DISCONNECTED_INPUT = JoystickInput(0.0, 0.0, False, False, frozenset(), False)


def _default_episode_buttons() -> dict[int, str]:
    return {BTN_SOUTH: "next", BTN_WEST: "rerecord", BTN_EAST: "stop"}


@dataclass(frozen=True)
class GamepadConfig:
    """Which axes and buttons of the pad mean what. See the module docstring for defaults.

    ``dead_zone`` is a fraction of full deflection below which a stick reads 0; beyond it the
    reading is rescaled so it still reaches 1 at full deflection without a jump.
    """

    forward_axis: int = ABS_Y
    turn_axis: int = ABS_X
    invert_forward: bool = True
    invert_turn: bool = True
    dead_zone: float = 0.1
    deadman_button: int = BTN_TL
    turbo_button: int | None = BTN_TR
    episode_buttons: Mapping[int, str] = field(default_factory=_default_episode_buttons)

    def __post_init__(self) -> None:
        if not (isinstance(self.dead_zone, (int, float)) and 0.0 <= self.dead_zone < 1.0):
            raise ValueError(f"GamepadConfig.dead_zone must be a fraction in [0, 1), got {self.dead_zone!r}")
        if self.forward_axis == self.turn_axis:
            raise ValueError(
                f"GamepadConfig.forward_axis and turn_axis are both {self.forward_axis}; pick two different axes"
            )
        unknown = set(self.episode_buttons.values()) - EPISODE_BUTTONS
        if unknown:
            raise ValueError(
                f"GamepadConfig.episode_buttons maps to {sorted(unknown)}; expected only {sorted(EPISODE_BUTTONS)}"
            )
        codes = [self.deadman_button, *self.episode_buttons]
        if self.turbo_button is not None:
            codes.append(self.turbo_button)
        if len(codes) != len(set(codes)):
            raise ValueError(
                "GamepadConfig uses one button code for two roles "
                f"(deadman {self.deadman_button}, turbo {self.turbo_button}, "
                f"episode {dict(self.episode_buttons)}); give each role its own button"
            )
        object.__setattr__(self, "episode_buttons", dict(self.episode_buttons))

    @property
    def axes(self) -> tuple[int, int]:
        return (self.forward_axis, self.turn_axis)


def normalise_axis(value: int, minimum: int, maximum: int, dead_zone: float) -> float:
    """Raw axis value to -1..1 around the range's centre, with a continuous dead zone."""
    half_span = (maximum - minimum) / 2.0
    deflection = (value - (minimum + half_span)) / half_span
    deflection = max(-1.0, min(1.0, deflection))
    magnitude = abs(deflection)
    if magnitude <= dead_zone:
        return 0.0
    return math.copysign((magnitude - dead_zone) / (1.0 - dead_zone), deflection)


class GamepadState:
    """Pure state machine: evdev-like (type, code, value) events in, `JoystickInput` out.

    Changes are applied at each SYN_REPORT, as the kernel groups them. After SYN_DROPPED the
    kernel has lost events, so everything until the next SYN_REPORT is discarded, the deadman
    reads released, and ``needs_resync`` stays True until `resync` supplies the device's
    current key and axis state.
    """

    def __init__(
        self,
        config: GamepadConfig,
        axis_ranges: Mapping[int, tuple[int, int]],
        initial_axis_values: Mapping[int, int] | None = None,
    ) -> None:
        for axis in config.axes:
            if axis not in axis_ranges:
                raise ValueError(
                    f"no range known for axis code {axis}; the device does not report it "
                    "(check GamepadConfig.forward_axis / turn_axis with evtest)"
                )
            low, high = axis_ranges[axis]
            if not low < high:
                raise ValueError(f"axis code {axis} has an empty range {low}..{high}")
        self._config = config
        self._ranges = {axis: axis_ranges[axis] for axis in config.axes}
        self._axis_values = {axis: (low + high) // 2 for axis, (low, high) in self._ranges.items()}
        if initial_axis_values:
            self._axis_values.update({a: v for a, v in initial_axis_values.items() if a in self._ranges})
        self._pressed: set[int] = set()
        self._pending_axes: dict[int, int] = {}
        self._pending_keys: dict[int, int] = {}
        self._presses: set[str] = set()
        self._dropping = False
        self._needs_resync = False
        self._connected = True

    @property
    def needs_resync(self) -> bool:
        return self._needs_resync

    @property
    def connected(self) -> bool:
        return self._connected

    def feed(self, ev_type: int, code: int, value: int) -> None:
        if ev_type == EV_SYN:
            self._on_sync(code)
        elif self._dropping:
            return
        elif ev_type == EV_ABS and code in self._ranges:
            self._pending_axes[code] = value
        elif ev_type == EV_KEY and value in (KEY_RELEASED, KEY_PRESSED):
            # value 2 is key auto-repeat: not a new press, so not a new episode command.
            self._pending_keys[code] = value

    def _on_sync(self, code: int) -> None:
        if code == SYN_DROPPED:
            self._dropping = True
            self._needs_resync = True
            self._pending_axes.clear()
            self._pending_keys.clear()
            self._pressed.discard(self._config.deadman_button)
        elif code == SYN_REPORT:
            if self._dropping:
                self._dropping = False
                return
            self._axis_values.update(self._pending_axes)
            for key, value in self._pending_keys.items():
                self._apply_key(key, value == KEY_PRESSED)
            self._pending_axes.clear()
            self._pending_keys.clear()

    def _apply_key(self, key: int, down: bool) -> None:
        if down and key not in self._pressed:
            role = self._config.episode_buttons.get(key)
            if role is not None:
                self._presses.add(role)
        if down:
            self._pressed.add(key)
        else:
            self._pressed.discard(key)

    def resync(self, pressed_keys: Iterable[int], axis_values: Mapping[int, int]) -> None:
        """Replace the state with the device's actual one after SYN_DROPPED.

        Keys found held are not counted as episode presses: their press edge was lost.
        """
        self._pressed = set(pressed_keys)
        self._axis_values.update({a: v for a, v in axis_values.items() if a in self._ranges})
        self._needs_resync = False

    def disconnect(self) -> None:
        self._connected = False
        self._pressed.clear()
        self._presses.clear()
        self._pending_axes.clear()
        self._pending_keys.clear()

    def read(self) -> JoystickInput:
        """The current snapshot; episode presses are handed out once and then cleared."""
        if not self._connected:
            return DISCONNECTED_INPUT
        presses = frozenset(self._presses)
        self._presses.clear()
        config = self._config
        return JoystickInput(
            forward=self._axis(config.forward_axis, config.invert_forward),
            turn=self._axis(config.turn_axis, config.invert_turn),
            deadman=(not self._needs_resync) and config.deadman_button in self._pressed,
            turbo=config.turbo_button is not None and config.turbo_button in self._pressed,
            buttons=presses,
            connected=True,
        )

    def _axis(self, axis: int, invert: bool) -> float:
        low, high = self._ranges[axis]
        reading = normalise_axis(self._axis_values[axis], low, high, self._config.dead_zone)
        return -reading if invert and reading != 0.0 else reading


class InputDeviceLike(Protocol):
    """What `Gamepad` needs of an ``evdev.InputDevice`` (so tests can inject a fake)."""

    name: str

    @property
    def path(self) -> str | bytes: ...  # evdev keeps the path it was given, str or bytes

    def read(self) -> Iterable[Any]: ...
    def absinfo(self, axis_num: int) -> Any: ...
    def active_keys(self) -> list[int]: ...
    def capabilities(self, verbose: Literal[False] = ..., absinfo: bool = ...) -> Mapping[int, list[int]]: ...
    def close(self) -> None: ...


def _open_evdev(path: str) -> InputDeviceLike:
    try:
        import evdev
    except ImportError as exc:  # evdev exists only on Linux
        raise LinkError(
            "gamepad input needs the 'evdev' package (Linux only): install it with pip install evdev"
        ) from exc
    return evdev.InputDevice(path)


def _list_evdev() -> list[str]:
    try:
        import evdev
    except ImportError:
        return []
    return sorted(evdev.list_devices())


class Gamepad:
    """A gamepad read without blocking, once per control tick through `read`.

    ``device`` is a path (``/dev/input/by-id/...-event-joystick`` survives replugging; a bare
    ``/dev/input/eventN`` may change number) or a case-insensitive part of the device name;
    None picks the first device that has the configured axes and deadman button.

    On unplug `read` reports `DISCONNECTED_INPUT` (deadman released) and retries opening with
    exponential back-off from ``reopen_initial_s`` to ``reopen_max_s``. After a reopen the
    deadman must be pressed again: a held button gives no new press event.

    Raises `LinkError` from the constructor if the device cannot be found or opened; the message
    says how to fix the device, not which other input to use (the front end knows what fits).
    """

    def __init__(
        self,
        config: GamepadConfig | None = None,
        device: str | None = None,
        *,
        open_device: Callable[[str], InputDeviceLike] = _open_evdev,
        list_devices: Callable[[], list[str]] = _list_evdev,
        clock: Callable[[], float] = time.monotonic,
        reopen_initial_s: float = 0.5,
        reopen_max_s: float = 5.0,
    ) -> None:
        if not 0.0 < reopen_initial_s <= reopen_max_s:
            raise ValueError(
                f"reopen back-off must satisfy 0 < reopen_initial_s <= reopen_max_s, got "
                f"{reopen_initial_s} and {reopen_max_s}"
            )
        self._config = config or GamepadConfig()
        self._device_spec = device
        self._open_device = open_device
        self._list_devices = list_devices
        self._clock = clock
        self._reopen_initial_s = reopen_initial_s
        self._reopen_max_s = reopen_max_s
        self._reopen_delay_s = reopen_initial_s
        self._next_reopen_s = 0.0
        self._device: InputDeviceLike | None = None
        self._state: GamepadState | None = None
        self._closed = False
        self.disconnects = 0
        self.reopens = 0
        self._attach(self._find_device())

    @property
    def connected(self) -> bool:
        return self._device is not None

    @property
    def device_path(self) -> str | None:
        return None if self._device is None else os.fsdecode(self._device.path)

    def _find_device(self) -> InputDeviceLike:
        spec = self._device_spec
        if spec is not None and spec.startswith("/"):
            return self._open_path(spec)
        seen: list[str] = []
        for path in self._list_devices():
            try:
                candidate = self._open_device(path)
            except OSError:
                continue
            if self._matches(candidate, spec):
                return candidate
            seen.append(f"{path} ({candidate.name})")
            candidate.close()
        wanted = f"named like {spec!r}" if spec else "with the configured sticks and deadman button"
        found = "; found: " + ", ".join(seen) if seen else "; no input devices are readable"
        raise LinkError(
            f"no gamepad {wanted}{found}. Plug one in (and check you are in the 'input' group) or pass its path"
        )

    def _open_path(self, path: str) -> InputDeviceLike:
        try:
            return self._open_device(path)
        except PermissionError as exc:
            raise LinkError(f"no permission to read the gamepad at {path}: add this user to the 'input' group") from exc
        except OSError as exc:
            raise LinkError(
                f"no gamepad at {path} ({exc.strerror or exc}): plug it in or pass the right device"
            ) from exc

    def _matches(self, candidate: InputDeviceLike, spec: str | None) -> bool:
        if spec is not None:
            return spec.casefold() in str(candidate.name).casefold()
        capabilities = candidate.capabilities(absinfo=False)
        axes = set(capabilities.get(EV_ABS, ()))
        keys = set(capabilities.get(EV_KEY, ()))
        return set(self._config.axes) <= axes and self._config.deadman_button in keys

    def _attach(self, device: InputDeviceLike) -> None:
        ranges: dict[int, tuple[int, int]] = {}
        values: dict[int, int] = {}
        try:
            for axis in self._config.axes:
                info = device.absinfo(axis)
                ranges[axis] = (info.min, info.max)
                values[axis] = info.value
            state = GamepadState(self._config, ranges, values)
        except (OSError, ValueError) as exc:
            device.close()
            raise LinkError(
                f"input device {os.fsdecode(device.path)} ({device.name}) does not report the configured "
                f"axes {self._config.axes}: {exc}. Pick another device or change the axis codes"
            ) from exc
        self._device = device
        self._state = state
        self._reopen_delay_s = self._reopen_initial_s

    def read(self) -> JoystickInput:
        """Drain pending events and return the current snapshot; never blocks, survives unplug."""
        if self._closed:
            return DISCONNECTED_INPUT
        if self._device is None:
            self._try_reopen()
            if self._device is None:
                return DISCONNECTED_INPUT
        assert self._state is not None
        try:
            for event in self._device.read():
                self._state.feed(event.type, event.code, event.value)
            self._resync_if_needed()
        except BlockingIOError:
            self._resync_if_needed()
        except OSError:
            # ENODEV on unplug; any other read failure is treated the same way, because a
            # teleop source that raises would take the control loop down with it.
            self._lose_device()
            return DISCONNECTED_INPUT
        return self._state.read()

    def _resync_if_needed(self) -> None:
        assert self._state is not None and self._device is not None
        if self._state.needs_resync:
            values = {axis: self._device.absinfo(axis).value for axis in self._config.axes}
            self._state.resync(self._device.active_keys(), values)

    def _lose_device(self) -> None:
        assert self._device is not None and self._state is not None
        self.disconnects += 1
        self._state.disconnect()
        try:
            self._device.close()
        except OSError:
            pass  # the node is already gone; nothing left to release
        self._device = None
        self._next_reopen_s = self._clock() + self._reopen_delay_s

    def _try_reopen(self) -> None:
        now = self._clock()
        if now < self._next_reopen_s:
            return
        try:
            device = self._find_device()
            self._attach(device)
        except LinkError:
            self._reopen_delay_s = min(self._reopen_delay_s * 2.0, self._reopen_max_s)
            self._next_reopen_s = now + self._reopen_delay_s
            return
        self.reopens += 1

    def close(self) -> None:
        """Release the device; idempotent. Later reads report `DISCONNECTED_INPUT`."""
        self._closed = True
        if self._device is not None:
            try:
                self._device.close()
            except OSError:
                pass
            self._device = None

    def __enter__(self) -> Gamepad:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
