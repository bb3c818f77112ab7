"""The daemon's configuration: a TOML file checked against a declarative schema.

Owns: the schema (every section, key, type, range or choices, default and description, kept
on the frozen dataclass fields themselves so there is one source of truth), reading the file
with tomllib, applying overrides, and turning every problem into one ``ConfigError`` that names
the file, the key path, the value and what was expected. Must never: open a port, touch the
robot, create a directory, or fall back to defaults when the file is missing or wrong (a robot
that starts on a config nobody wrote is worse than one that refuses to start, row 21).

``load_config`` runs before anything else in the daemon, so a bad file stops start-up while
the robot is still untouched.
"""

from __future__ import annotations

import dataclasses
import difflib
import ipaddress
import math
import os
import re
import shlex
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_proto.units import DEFAULT_ACCELERATION, DEFAULT_MAX_WHEEL_SPEED, S16_MAX

DEFAULT_CONFIG_PATH = Path("/etc/scoutd/scoutd.toml")
EXAMPLE_CONFIG = "systemd/scoutd.toml"

#: The wire limit at 38400 baud (protocol §14): one VM exchange per 15.6 ms. Kept here, not
#: imported from the runtime, so loading a config pulls in no loop or driver code; a test
#: holds the copies equal.
WIRE_LIMIT_HZ = 64.0
#: sun_path holds 108 bytes including the terminating NUL.
MAX_SOCKET_PATH_BYTES = 107
STANDARD_SONAR_ORDER = (0, 2, 15, 1, 14, 3, 13, 4, 12, 5, 11, 6, 10, 7, 9, 8)


class ConfigError(ValueError):
    """The configuration cannot be used. ``problems`` lists (key path, message) pairs."""

    def __init__(self, source: str, problems: Sequence[tuple[str, str]], *, hint: str | None = None) -> None:
        self.source = source
        self.problems = list(problems)
        if len(self.problems) == 1:
            key, message = self.problems[0]
            text = f"{source}: {key}: {message}" if key else f"{source}: {message}"
        else:
            lines = [f"{source}: {len(self.problems)} problems:"]
            lines += [f"  {key}: {message}" if key else f"  {message}" for key, message in self.problems]
            text = "\n".join(lines)
        if hint:
            text += f"\n{hint}"
        super().__init__(text)


# -- the schema ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Spec:
    """What one key accepts. ``kind`` is "int", "float", "bool", "str", "int_list" or "str_list"."""

    kind: str
    description: str
    minimum: float | None = None
    maximum: float | None = None
    #: True: the minimum itself is not allowed (rate_hz > 0).
    exclusive_minimum: bool = False
    choices: tuple[Any, ...] | None = None
    #: For int_list (and str_list: length only): allowed length range and item range.
    length: tuple[int, int] | None = None
    items: tuple[int, int] | None = None
    #: Extra check returning an error message (what was expected) or None.
    check: Callable[[Any], str | None] | None = None
    #: (key, value): the key is validated only while that sibling key has that value.
    only_when: tuple[str, Any] | None = None
    #: Show the value in octal in messages (file modes).
    octal: bool = False


def setting(default: Any, kind: str, description: str, **spec: Any) -> Any:
    return field(default=default, metadata={"spec": Spec(kind, description, **spec)})


def _absolute_path(value: str) -> str | None:
    return None if value.startswith("/") else "an absolute path (starting with /)"


def _socket_path(value: str) -> str | None:
    if value.startswith("@"):
        return "a file path; abstract-namespace sockets are never used (anyone could bind them)"
    if not value.startswith("/"):
        return "an absolute path (starting with /)"
    if len(os.fsencode(value)) > MAX_SOCKET_PATH_BYTES:
        return f"a path of at most {MAX_SOCKET_PATH_BYTES} bytes (the Unix socket address limit)"
    return None


def _socket_mode(value: int) -> str | None:
    if value & 0o007:
        return "a mode that gives other users no access (e.g. 0o660); the group decides who may connect"
    if value & 0o600 != 0o600:
        return "a mode that lets the daemon's own user read and write (e.g. 0o660)"
    return None


def _distinct(value: Sequence[int]) -> str | None:
    return None if len(set(value)) == len(value) else "each sonar at most once"


def _command_line(value: str) -> str | None:
    try:
        shlex.split(value)
    except ValueError as exc:
        return f"a command line that splits into words ({exc})"
    return None


def _nonempty(value: str) -> str | None:
    return None if value.strip() else "a non-empty string"


#: Who can drive a daemon's demonstration (scoutd.service.daemon, ``_handover_source``).
TELEOP_INPUTS = ("gamepad", "socket", "foxglove")


def _teleop_input(value: str) -> str | None:
    if value in TELEOP_INPUTS:
        return None
    expected = "one of " + ", ".join(_show(c) for c in TELEOP_INPUTS)
    if value == "keyboard":
        why = "the daemon has no terminal for a keyboard; `scoutctl demo --input keyboard` drives from yours"
        return f"{expected}: {why}, through the driver's seat"
    return expected + _suggest(value, TELEOP_INPUTS)


def _deadman_button(value: str) -> str | None:
    from drivers.joystick import BUTTON_CODES, GamepadConfig

    if value not in BUTTON_CODES:
        return f"a gamepad button's evdev name such as BTN_TL (one of {', '.join(BUTTON_CODES)})"
    try:
        GamepadConfig(deadman_button=BUTTON_CODES[value])
    except ValueError:
        return "a button of no other role (BTN_TR is turbo; BTN_SOUTH, BTN_WEST, BTN_EAST end episodes)"
    return None


def _group_name(value: str) -> str | None:
    return None if re.fullmatch(r"[a-z_][a-z0-9_-]*\$?", value) else "a group name such as scout"


def _interface_name(value: str) -> str | None:
    return None if re.fullmatch(r"[A-Za-z0-9_.:-]{1,15}", value) else "a network interface name such as can0"


@dataclass(frozen=True)
class RobotSection:
    url: str = setting("/dev/scout", "str", "serial device or pyserial URL of the robot", check=_nonempty)
    baud: int = setting(38400, "int", "serial line rate", choices=(4800, 9600, 19200, 38400))
    watchdog_s: int = setting(
        1,
        "int",
        "controller watchdog CONF_TM: the robot stops this long after the last frame "
        "(0, which disables it, is not allowed)",
        minimum=1,
        maximum=255,
    )
    sonar_rate_4ms: int = setting(15, "int", "time between sonar firings, x 4 ms", minimum=1, maximum=255)
    sonar_order: tuple[int, ...] = setting(
        STANDARD_SONAR_ORDER,
        "int_list",
        "sonar firing order, sonar numbers 0..15",
        length=(1, 16),
        items=(0, 15),
        check=_distinct,
    )


@dataclass(frozen=True)
class LoopSection:
    rate_hz: float = setting(
        10.0, "float", "control loop rate", minimum=0, exclusive_minimum=True, maximum=WIRE_LIMIT_HZ
    )
    link_stale_s: float = setting(
        0.2,
        "float",
        "no reply for this long marks the link stale and stops the robot until intact replies return",
        minimum=0.01,
        maximum=10.0,
    )
    link_latch_after_s: float = setting(
        1.0,
        "float",
        "a stale link lasting this long latches the stop until "
        "`scoutctl reset` (shorter ones, line noise, need nobody)",
        minimum=0.01,
        maximum=60.0,
    )


@dataclass(frozen=True)
class SafetySection:
    command_timeout_s: float = setting(
        0.5, "float", "with no fresh command for this long the robot is stopped", minimum=0.05, maximum=5.0
    )
    max_wheel_speed: int = setting(
        DEFAULT_MAX_WHEEL_SPEED, "int", "wheel speed limit, 0.1 in/s", minimum=1, maximum=S16_MAX
    )
    max_wheel_accel: float = setting(
        float(DEFAULT_ACCELERATION),
        "float",
        "wheel acceleration limit, 0.1 in/s^2",
        minimum=0,
        exclusive_minimum=True,
        maximum=S16_MAX,
    )


@dataclass(frozen=True)
class TeleopSection:
    input: str = setting(
        "gamepad",
        "str",
        "who drives a demonstration nobody holds the seat for: the robot's gamepad, a socket client, "
        "a live-view viewer (keyboard needs a terminal: `scoutctl demo --input keyboard` drives through the seat)",
        check=_teleop_input,
    )
    device: str = setting("", "str", "input device path; empty: the first gamepad found")
    max_linear_m_s: float = setting(
        0.3, "float", "forward speed at full stick", minimum=0, exclusive_minimum=True, maximum=1.0
    )
    max_angular_rad_s: float = setting(
        0.8, "float", "turn rate at full stick", minimum=0, exclusive_minimum=True, maximum=6.0
    )
    deadman_button: str = setting(
        "BTN_TL", "str", "the robot moves only while this button is held", check=_deadman_button
    )


@dataclass(frozen=True)
class PathsSection:
    state_dir: str = setting(
        "/var/lib/scoutd", "str", "demonstrations, models, state kept across restarts", check=_absolute_path
    )
    runtime_dir: str = setting("/run/scoutd", "str", "files that live only while the daemon runs", check=_absolute_path)


@dataclass(frozen=True)
class SocketSection:
    path: str = setting("/run/scoutd/control.sock", "str", "control socket for scoutctl", check=_socket_path)
    group: str = setting("scout", "str", "members of this group may use the control socket", check=_group_name)
    mode: int = setting(
        0o660, "int", "file mode of the control socket", minimum=0, maximum=0o777, check=_socket_mode, octal=True
    )


@dataclass(frozen=True)
class MonitorSection:
    on_alert: str = setting(
        "stop", "str", "what the on-line monitor does when the behaviour drifts", choices=("stop", "slow")
    )
    page_command: str = setting("", "str", "command run on a demonstration request; empty: none", check=_command_line)


_CAN = ("kind", "odrive-can")


@dataclass(frozen=True)
class DriveSection:
    kind: str = setting("serial", "str", "how the wheels are driven", choices=("serial", "odrive-can"))
    can_interface: str = setting("socketcan", "str", "python-can interface", check=_nonempty, only_when=_CAN)
    can_channel: str = setting("can0", "str", "CAN network interface", check=_interface_name, only_when=_CAN)
    can_bitrate: int = setting(
        250000, "int", "CAN bit rate, bit/s", choices=(125000, 250000, 500000, 1000000), only_when=_CAN
    )
    right_node_id: int = setting(
        0, "int", "ODrive CAN node id of the right wheel", minimum=0, maximum=63, only_when=_CAN
    )
    left_node_id: int = setting(1, "int", "ODrive CAN node id of the left wheel", minimum=0, maximum=63, only_when=_CAN)
    wheel_radius_m: float = setting(0.0825, "float", "wheel radius", minimum=0.01, maximum=0.5, only_when=_CAN)
    gear_ratio: float = setting(
        1.0, "float", "motor turns per wheel turn", minimum=0, exclusive_minimum=True, maximum=1000.0, only_when=_CAN
    )
    right_direction: int = setting(
        1, "int", "+1 or -1: sign of a forward turn of the right motor", choices=(1, -1), only_when=_CAN
    )
    left_direction: int = setting(
        -1, "int", "+1 or -1: sign of a forward turn of the left motor", choices=(1, -1), only_when=_CAN
    )
    heartbeat_timeout_s: float = setting(
        0.3, "float", "an ODrive silent for this long latches a drive fault", minimum=0.05, maximum=5.0, only_when=_CAN
    )


def _listen_address(value: str) -> str | None:
    try:
        ipaddress.ip_address(value)
    except ValueError:
        return (
            "an IP address to listen on, such as 127.0.0.1 (this computer only) or 0.0.0.0 "
            "(every network: the protocol has no authentication)"
        )
    return None


@dataclass(frozen=True)
class LiveSection:
    enabled: bool = setting(False, "bool", "serve the Foxglove live view (WebSocket, foxglove.sdk.v1)")
    address: str = setting(
        "127.0.0.1",
        "str",
        "address the live view listens on; anything but 127.0.0.1 exposes it to the network",
        check=_listen_address,
    )
    port: int = setting(8765, "int", "TCP port of the live view", minimum=1, maximum=65535)
    rate_hz: float = setting(
        5.0,
        "float",
        "most often a viewer is sent the moving channels (scan, frames, pose, wheels, monitor); events go at once",
        minimum=0.1,
        maximum=100.0,
    )
    allow_teleop: bool = setting(
        False,
        "bool",
        "accept velocity commands from Foxglove's Teleop panel (no authentication: trusted network or SSH tunnel only)",
    )


#: Zenoh endpoints the fleet accepts: a link protocol, a host (name, IPv4, or [IPv6]) and a port.
_ENDPOINT = re.compile(r"(tcp|tls|quic|udp)/(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9.-]+):([0-9]{1,5})")


def _endpoints(value: Sequence[str]) -> str | None:
    for endpoint in value:
        match = _ENDPOINT.fullmatch(endpoint)
        if not match or not 1 <= int(match[3]) <= 65535:
            return (
                f'Zenoh endpoints such as "tcp/192.168.1.10:7447" or "tls/0.0.0.0:7447"; {_show(endpoint)} is not one'
            )
    return None


def _robot_id(value: str) -> str | None:
    # One chunk of a Zenoh key expression: no "/", and none of its wildcard characters.
    if value == "" or re.fullmatch(r"[A-Za-z0-9_-]{1,64}", value):
        return None
    return "letters, digits, - and _ only (at most 64), e.g. scout-2; empty: the host name"


def _member_names(value: Sequence[str]) -> str | None:
    for name in value:
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._@-]{0,63}", name):
            return (
                'user names or certificate common names such as "workstation" (letters, digits, . _ - @, '
                f"at most 64); {_show(name)} is not one"
            )
    return None


def _optional_absolute_path(value: str) -> str | None:
    return None if value == "" else _absolute_path(value)


@dataclass(frozen=True)
class FleetSection:
    """Eclipse Zenoh, peer to peer (docs/fleet.md). With no endpoints the robot joins no fleet
    and opens no port; this is the default."""

    robot_id: str = setting(
        "", "str", "this robot's name in the fleet (superscout/<robot_id>/...); empty: the host name", check=_robot_id
    )
    listen: tuple[str, ...] = setting(
        (), "str_list", "Zenoh endpoints to listen on; empty: none", length=(0, 16), check=_endpoints
    )
    connect: tuple[str, ...] = setting(
        (),
        "str_list",
        "Zenoh endpoints to connect to (the workstation, a router, other robots); empty: none",
        length=(0, 64),
        check=_endpoints,
    )
    user: str = setting(
        "", "str", "user name for Zenoh user/password authentication; empty: no authentication (trusted network only)"
    )
    password_file: str = setting(
        "",
        "str",
        "file of user:password lines: this node's own password and every peer it accepts (mode 0600)",
        check=_optional_absolute_path,
    )
    tls_root_ca: str = setting(
        "", "str", "PEM certificate of the fleet's certificate authority", check=_optional_absolute_path
    )
    tls_certificate: str = setting(
        "", "str", "PEM certificate of this node, signed by tls_root_ca", check=_optional_absolute_path
    )
    tls_private_key: str = setting(
        "", "str", "PEM private key of tls_certificate (mode 0600)", check=_optional_absolute_path
    )
    operators: tuple[str, ...] = setting(
        (),
        "str_list",
        "Zenoh user names or TLS certificate common names allowed to install models and stop or start "
        "anything on this robot; others authenticated may only read; empty: every authenticated peer",
        length=(0, 64),
        check=_member_names,
    )

    @property
    def configured(self) -> bool:
        """True when the robot joins a fleet: at least one endpoint to listen on or connect to."""
        return bool(self.listen or self.connect)


@dataclass(frozen=True)
class LogSection:
    level: str = setting("info", "str", "log level", choices=("debug", "info", "warning", "error"))


SECTIONS: dict[str, type] = {
    "robot": RobotSection,
    "loop": LoopSection,
    "safety": SafetySection,
    "teleop": TeleopSection,
    "paths": PathsSection,
    "socket": SocketSection,
    "monitor": MonitorSection,
    "drive": DriveSection,
    "live": LiveSection,
    "fleet": FleetSection,
    "log": LogSection,
}


@dataclass(frozen=True)
class Config:
    robot: RobotSection = field(default_factory=RobotSection)
    loop: LoopSection = field(default_factory=LoopSection)
    safety: SafetySection = field(default_factory=SafetySection)
    teleop: TeleopSection = field(default_factory=TeleopSection)
    paths: PathsSection = field(default_factory=PathsSection)
    socket: SocketSection = field(default_factory=SocketSection)
    monitor: MonitorSection = field(default_factory=MonitorSection)
    drive: DriveSection = field(default_factory=DriveSection)
    live: LiveSection = field(default_factory=LiveSection)
    fleet: FleetSection = field(default_factory=FleetSection)
    log: LogSection = field(default_factory=LogSection)
    #: The file it came from (None: built from defaults in code).
    source: str | None = field(default=None, compare=False)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (lists, not tuples) that round-trips through ``load_config``."""
        out: dict[str, dict[str, Any]] = {}
        for name in SECTIONS:
            section = getattr(self, name)
            out[name] = {
                f.name: list(v) if isinstance(v := getattr(section, f.name), tuple) else v
                for f in dataclasses.fields(section)
            }
        return out


def schema() -> dict[str, dict[str, tuple[Spec, Any]]]:
    """Every section's keys with their Spec and default (for docs and `scoutctl config`)."""
    return {
        name: {f.name: (f.metadata["spec"], f.default) for f in dataclasses.fields(cls)}
        for name, cls in SECTIONS.items()
    }


# -- checking one value --------------------------------------------------------------------
def _expected_number(spec: Spec, noun: str) -> str:
    parts = []
    if spec.minimum is not None:
        parts.append(f"above {spec.minimum:g}" if spec.exclusive_minimum else f"at least {spec.minimum:g}")
    if spec.maximum is not None:
        parts.append(f"at most {spec.maximum:g}")
    return f"{noun} " + " and ".join(parts) if parts else noun


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_value(spec: Spec, value: Any) -> tuple[Any, str | None]:
    """(converted value, None) or (value, what was expected)."""
    kind = spec.kind
    if kind == "int":
        if not _is_int(value):
            return value, _expected_int(spec)
    elif kind == "float":
        if not (_is_int(value) or isinstance(value, float)) or not math.isfinite(value):
            return value, _expected_number(spec, "a finite number")
        value = float(value)
    elif kind == "bool":
        if not isinstance(value, bool):
            return value, "true or false"
    elif kind == "str":
        if not isinstance(value, str):
            return value, "a string (in double quotes)"
    elif kind == "int_list":
        if not isinstance(value, list) or not all(_is_int(v) for v in value):
            return value, "a list of whole numbers"
        value = tuple(value)
        lo, hi = spec.length or (0, len(value))
        if not lo <= len(value) <= hi:
            return value, f"a list of {lo}..{hi} entries, got {len(value)}"
        if spec.items is not None:
            ilo, ihi = spec.items
            bad = [v for v in value if not ilo <= v <= ihi]
            if bad:
                return value, f"entries {ilo}..{ihi}; {bad[0]} is not"
    elif kind == "str_list":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            return value, 'a list of strings, e.g. ["tcp/0.0.0.0:7447"]'
        value = tuple(value)
        lo, hi = spec.length or (0, len(value))
        if not lo <= len(value) <= hi:
            return value, f"a list of {lo}..{hi} entries, got {len(value)}"
    else:  # a schema bug, not a user error
        raise TypeError(f"unknown schema kind {kind!r}")
    if spec.choices is not None and value not in spec.choices:
        return value, "one of " + ", ".join(_show(c) for c in spec.choices) + _suggest(value, spec.choices)
    if kind in ("int", "float"):
        too_low = spec.minimum is not None and (
            value <= spec.minimum if spec.exclusive_minimum else value < spec.minimum
        )
        too_high = spec.maximum is not None and value > spec.maximum
        if too_low or too_high:
            return value, _expected_int(spec) if kind == "int" else _expected_number(spec, "a number")
    if spec.check is not None:
        problem = spec.check(value)
        if problem:
            return value, problem
    return value, None


def _expected_int(spec: Spec) -> str:
    if spec.choices is not None:
        return "one of " + ", ".join(_show(c) for c in spec.choices)
    return _expected_number(spec, "a whole number")


def _show(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple):
        return "[" + ", ".join(_show(v) for v in value) + "]"
    return repr(value)


def _suggest(word: Any, candidates) -> str:
    if not isinstance(word, str):
        return ""
    close = difflib.get_close_matches(word, [str(c) for c in candidates], n=1, cutoff=0.6)
    return f' (did you mean "{close[0]}"?)' if close else ""


# -- reading -------------------------------------------------------------------------------
def _read_toml(path: Path) -> dict[str, Any]:
    source = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(
            source,
            [("", "no such configuration file")],
            hint=f"Copy the example {EXAMPLE_CONFIG} to {DEFAULT_CONFIG_PATH} "
            f"(install -D -m 0640 {EXAMPLE_CONFIG} {DEFAULT_CONFIG_PATH}) "
            "or pass --config PATH.",
        ) from None
    except IsADirectoryError:
        raise ConfigError(source, [("", "is a directory, not a TOML file")]) from None
    except PermissionError:
        raise ConfigError(
            source,
            [("", "cannot be read by this user (permission denied)")],
            hint="Make it readable by the daemon's group: chgrp scoutd FILE && chmod 0640 FILE.",
        ) from None
    except OSError as exc:
        raise ConfigError(source, [("", f"cannot be read: {exc.strerror or exc}")]) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(source, [("", f"line {line}: not UTF-8 text (byte {raw[exc.start]:#04x})")]) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message = str(exc)
        where = re.search(r"\(at line (\d+), column (\d+)\)", message)
        if where:
            reason = message[: where.start()].strip()
            detail = f"TOML syntax error at line {where[1]}, column {where[2]}: {reason}"
        else:
            detail = f"TOML syntax error: {message}"
        raise ConfigError(source, [("", detail)]) from None


def _merge_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Apply ``{"loop.rate_hz": 20}`` (or nested dicts) onto ``data``; return problems."""
    problems = []
    for dotted, value in overrides.items():
        if isinstance(value, Mapping) and "." not in dotted:
            for key, inner in value.items():
                problems += _merge_overrides(data, {f"{dotted}.{key}": inner})
            continue
        section, _, key = dotted.partition(".")
        if not key:
            problems.append((dotted, "an override must name section.key, e.g. loop.rate_hz"))
            continue
        table = data.setdefault(section, {})
        if isinstance(table, dict):
            table[key] = value
        else:
            problems.append((section, f"is {_show(table)} in the file, not a [{section}] table"))
    return problems


def _build(data: Mapping[str, Any]) -> tuple[dict[str, Any], list[tuple[str, str]]]:
    problems: list[tuple[str, str]] = []
    sections: dict[str, Any] = {}
    for name in data:
        if name not in SECTIONS:
            problems.append(
                (
                    f"[{name}]",
                    "is not a known section"
                    + _suggest_key(name, SECTIONS, brackets=True)
                    + "; sections are "
                    + ", ".join(f"[{s}]" for s in SECTIONS),
                )
            )
    for name, cls in SECTIONS.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            problems.append((name, f"is {_show(table)}, expected a [{name}] table"))
            continue
        fields_by_name = {f.name: f for f in dataclasses.fields(cls)}
        for key in table:
            if key not in fields_by_name:
                problems.append(
                    (
                        f"{name}.{key}",
                        "is not a known key"
                        + _suggest_key(key, fields_by_name, name)
                        + f"; [{name}] has "
                        + ", ".join(fields_by_name),
                    )
                )
        values = {}
        for key, f in fields_by_name.items():
            if key not in table:
                continue
            spec: Spec = f.metadata["spec"]
            raw = table[key]
            if spec.only_when is not None:
                sibling, wanted = spec.only_when
                if table.get(sibling, fields_by_name[sibling].default) != wanted:
                    values[key] = raw  # kept as written: unused while the condition is off
                    continue
            value, expected = _check_value(spec, raw)
            if expected is not None:
                shown = f"{raw:#o}" if spec.octal and _is_int(raw) else _show(raw)
                problems.append((f"{name}.{key}", f"{shown} is wrong: expected {expected}"))
            else:
                values[key] = value
        sections[name] = values
    return sections, problems


def _suggest_key(word: str, candidates, section: str | None = None, *, brackets: bool = False) -> str:
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    if not close:
        return ""
    if brackets:
        return f" (did you mean [{close[0]}]?)"
    return f" (did you mean {section + '.' if section else ''}{close[0]}?)"


def _cross_checks(config: Config) -> list[tuple[str, str]]:
    problems = []
    period_s = 1.0 / config.loop.rate_hz
    if period_s >= config.robot.watchdog_s:
        problems.append(
            (
                "loop.rate_hz",
                f"{config.loop.rate_hz:g} Hz leaves {period_s:g} s between commands, "
                f"not less than robot.watchdog_s = {config.robot.watchdog_s}: the controller would "
                "stop the robot between ticks; raise the rate or the watchdog",
            )
        )
    if config.loop.link_latch_after_s < config.loop.link_stale_s:
        problems.append(
            (
                "loop.link_latch_after_s",
                (
                    f"{config.loop.link_latch_after_s:g} s is shorter than loop.link_stale_s = "
                    f"{config.loop.link_stale_s:g} s: a link cannot latch before it is stale; make it at least as long"
                ),
            )
        )
    if config.drive.kind == "odrive-can" and config.drive.right_node_id == config.drive.left_node_id:
        problems.append(
            (
                "drive.left_node_id",
                f"{config.drive.left_node_id} is also drive.right_node_id: each wheel needs its own ODrive node id",
            )
        )
    problems += _fleet_checks(config.fleet)
    return problems


def _fleet_checks(fleet: FleetSection) -> list[tuple[str, str]]:
    problems = []
    if bool(fleet.user) != bool(fleet.password_file):
        given, missing = ("fleet.user", "fleet.password_file") if fleet.user else ("fleet.password_file", "fleet.user")
        problems.append((missing, f"is missing while {given} is set: authentication needs both, or neither"))
    tls = {
        "fleet.tls_root_ca": fleet.tls_root_ca,
        "fleet.tls_certificate": fleet.tls_certificate,
        "fleet.tls_private_key": fleet.tls_private_key,
    }
    if any(tls.values()) and not all(tls.values()):
        missing = ", ".join(key for key, value in tls.items() if not value)
        problems.append((missing.split(", ")[0], f"is missing: TLS needs all of {', '.join(tls)} ({missing} empty)"))
    if fleet.operators and not (fleet.user or any(tls.values())):
        problems.append(
            (
                "fleet.operators",
                "names who may install models and stop robots, but without credentials no peer has a name: "
                "set fleet.user and fleet.password_file, or TLS (docs/fleet.md)",
            )
        )
    if all(tls.values()):
        plain = [e for e in fleet.listen + fleet.connect if not e.startswith("tls/")]
        if plain:
            problems.append(
                (
                    "fleet.listen" if plain[0] in fleet.listen else "fleet.connect",
                    f'"{plain[0]}" is not a tls/ endpoint while TLS is configured: every link must use it',
                )
            )
    return problems


def load_config(path: str | os.PathLike[str] | None = None, overrides: Mapping[str, Any] | None = None) -> Config:
    """Read, check and return the configuration at ``path`` (default /etc/scoutd/scoutd.toml).

    Keys missing from the file take their defaults; ``overrides`` (``{"loop.rate_hz": 20}``)
    are applied on top and checked the same way. Raises ConfigError naming the file, each
    bad key path, the value and what was expected; a missing file is an error, never a
    silent fall-back to defaults.
    """
    file = Path(DEFAULT_CONFIG_PATH if path is None else path)
    source = str(file)
    data = _read_toml(file)
    problems = _merge_overrides(data, overrides or {})
    sections, more = _build(data)
    problems += more
    if problems:
        raise ConfigError(source, problems)
    config = Config(**{name: SECTIONS[name](**values) for name, values in sections.items()}, source=source)
    problems = _cross_checks(config)
    if problems:
        raise ConfigError(source, problems)
    return config


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m scoutd.service.config [FILE] [--json]``: check a file, print what loads."""
    import argparse
    import json
    import sys

    parser = argparse.ArgumentParser(
        prog="python -m scoutd.service.config",
        description="Check a scoutd configuration file without starting anything.",
        epilog=f"example: python -m scoutd.service.config {EXAMPLE_CONFIG}",
    )
    parser.add_argument("file", nargs="?", default=str(DEFAULT_CONFIG_PATH), help="default %(default)s")
    parser.add_argument("--json", action="store_true", help="print the loaded configuration as JSON")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.file)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(config.to_dict(), indent=2))
    else:
        print(f"{args.file}: OK")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
