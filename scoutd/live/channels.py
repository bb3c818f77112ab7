"""What the robot knows, as Foxglove messages: the standard channels of the live view and of
recordings.

Owns: the topic names and schemas of the standard channels, and ``StandardChannels``, the pure
mapping from one control step (state, command, true pose, events, monitor reading) to encoded
messages, in SI units and REP-103/105 frames:

* ``/tf`` (``foxglove.FrameTransforms``): ``odom`` -> ``base_link`` from odometry; in simulation
  also ``world`` -> ``base_link_true`` from the true pose and ``world`` -> ``odom``, fixed at
  the first step (so odometry drift shows as the gap between the two robots).
* ``/sonar/scan`` (``foxglove.LaserScan`` in ``base_link``): sonar i at i x 22.5 degrees, counter-
  clockwise from straight ahead, which is already in order of angle, so start 0 and end
  337.5 degrees. A reading is measured from the transducer, which sits on the 7.5 in ring, so
  a range from the robot centre is the reading plus the ring radius. No echo (255) is +inf: the
  schema says nothing of missing returns, and +inf is the REP-117 "no return in range" that the
  3-D panel leaves undrawn. Per-sensor firing time is not included: the state package carries
  no firing times and does not say where the firing schedule stands, so any per-beam time would
  be a guess; every beam carries the step's time (docs/live-view.md).
* ``/odom/pose`` (``foxglove.PoseInFrame``) and ``/odom/path`` (``foxglove.PosesInFrame``, the
  last ``trail_length`` poses); ``/sim/true_path`` likewise from the true pose.
* ``/wheels``, ``/bumper``, ``/monitor`` (JSON with a JSON schema, for plots).
* ``/log`` (``foxglove.Log``): safety events, monitor alerts and demonstration requests.
* ``/sim/world`` (``foxglove.SceneUpdate`` in ``world``): walls and the task's ideal path, sent
  once per subscriber by the live view and once at the start of a recording.

Must never: do I/O, read a clock (times arrive as Unix nanoseconds), or keep a reference to a
caller's mutable data. Encoding happens here so the live view's publisher thread and the
recorder share one mapping; the control loop's thread never calls it.
"""

from __future__ import annotations

import json
import math
from collections import deque
from collections.abc import Container, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from foxglove.messages import (
    Color,
    FrameTransform,
    FrameTransforms,
    LaserScan,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from firmware_proto.state import BUMPER_ZONES, SONAR_COUNT, ScoutState
from firmware_proto.units import METRES_PER_INCH, tenth_inches_to_m, wheels_to_twist

TOPIC_TF = "/tf"
TOPIC_SCAN = "/sonar/scan"
TOPIC_POSE = "/odom/pose"
TOPIC_PATH = "/odom/path"
TOPIC_TRUE_PATH = "/sim/true_path"
TOPIC_WHEELS = "/wheels"
TOPIC_BUMPER = "/bumper"
TOPIC_MONITOR = "/monitor"
TOPIC_LOG = "/log"
TOPIC_WORLD = "/sim/world"

FRAME_WORLD = "world"
FRAME_ODOM = "odom"
FRAME_BASE = "base_link"
FRAME_BASE_TRUE = "base_link_true"

#: Sonar geometry, protocol reference §14: number 0 straight ahead, counter-clockwise.
SONAR_SPACING_RAD = 2.0 * math.pi / SONAR_COUNT
SONAR_RING_RADIUS_M = 7.5 * METRES_PER_INCH
NO_ECHO_IN = 255
#: A trail of 20 s at 10 Hz: long enough to see a manoeuvre, short enough to stay cheap.
DEFAULT_TRAIL_LENGTH = 200
#: In recordings the path trails go every 20th step (every 2 s at 10 Hz): every pose is already
#: on ``/odom/pose``, and a 200-pose trail on every step made a step about 18 kB instead of
#: under 1 kB and cost the loop thread about 0.2 ms (bench/recorder_cost.py).
RECORDING_TRAIL_EVERY_STEPS = 20

_NS = 1_000_000_000

_NUMBER = {"type": "number"}
_NUMBERS = {"type": "array", "items": {"type": "number"}}

#: JSON schemas of the plot channels (units in the field names where not SI).
JSON_SCHEMAS: dict[str, dict] = {
    TOPIC_WHEELS: {
        "title": "superscout.Wheels",
        "type": "object",
        "properties": {
            "command_right_m_s": _NUMBER,
            "command_left_m_s": _NUMBER,
            "speed_right_m_s": _NUMBER,
            "speed_left_m_s": _NUMBER,
            "linear_m_s": _NUMBER,
            "angular_rad_s": _NUMBER,
            "source": {"type": "string"},
            "latched": {"type": ["string", "null"]},
        },
    },
    TOPIC_BUMPER: {
        "title": "superscout.Bumper",
        "type": "object",
        "properties": {
            "pressed": {"type": "boolean"},
            "zones": {
                "type": "array",
                "items": {"type": "boolean"},
                "minItems": BUMPER_ZONES,
                "maxItems": BUMPER_ZONES,
            },
            "emergency_stop": {"type": "boolean"},
        },
    },
    TOPIC_MONITOR: {
        "title": "superscout.Monitor",
        "type": "object",
        "description": "distance to the characteristic vector; SI when the view is in inches "
        "(m) or inches per second (m/s), else the view's own units",
        "properties": {
            "distance": _NUMBER,
            "threshold": _NUMBER,
            "alerting": {"type": "boolean"},
            "alert": {"type": "number", "description": "1 while alerting, else 0 (for plots)"},
            "unit": {"type": "string"},
            "key_sensors": {"type": "array", "items": {"type": "integer"}},
            "key_values": _NUMBERS,
            "characteristic_vector": _NUMBERS,
        },
    },
}

#: The protobuf channels' schemas, each from the SDK's message type.
_FOXGLOVE_SCHEMAS = {
    TOPIC_TF: FrameTransforms.get_schema(),
    TOPIC_SCAN: LaserScan.get_schema(),
    TOPIC_POSE: PoseInFrame.get_schema(),
    TOPIC_PATH: PosesInFrame.get_schema(),
    TOPIC_TRUE_PATH: PosesInFrame.get_schema(),
    TOPIC_LOG: Log.get_schema(),
    TOPIC_WORLD: SceneUpdate.get_schema(),
}


@dataclass(frozen=True)
class ChannelSpec:
    """One standard channel: its topic, message encoding and schema."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes


def _channel_specs() -> dict[str, ChannelSpec]:
    specs = {}
    for topic, schema in _FOXGLOVE_SCHEMAS.items():
        specs[topic] = ChannelSpec(topic, "protobuf", schema.name, schema.encoding, bytes(schema.data))
    for topic, json_schema in JSON_SCHEMAS.items():
        specs[topic] = ChannelSpec(
            topic, "json", json_schema["title"], "jsonschema", json.dumps(json_schema, sort_keys=True).encode()
        )
    return specs


#: Every standard channel by topic.
CHANNELS: dict[str, ChannelSpec] = _channel_specs()
#: The channels a real robot has (no ground truth, no world).
SIM_ONLY_TOPICS = frozenset({TOPIC_TRUE_PATH, TOPIC_WORLD})


class StandardMessage(NamedTuple):
    """One encoded message of a standard channel, stamped with Unix nanoseconds (a named tuple:
    made several times a tick, and a frozen dataclass costs three times as much to make)."""

    topic: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class MonitorReading:
    """The on-line monitor at one step, in the view's units (``unit``: "in", "in/s", ...)."""

    distance: float | None
    threshold: float
    alerting: bool
    unit: str
    key_sensors: tuple[int, ...] = ()
    key_values: tuple[float, ...] = ()
    characteristic_vector: tuple[float, ...] = ()


@dataclass(frozen=True)
class StepEvent:
    """A safety or runtime event as the live view and recordings see it."""

    kind: str
    detail: Mapping[str, Any]


@dataclass(frozen=True)
class WorldScene:
    """The simulated world as drawn: walls (N, 4: x0, y0, x1, y1) and the ideal path (M, 2), m."""

    name: str
    walls: tuple[tuple[float, float, float, float], ...]
    ideal_path: tuple[tuple[float, float], ...] = ()

    @classmethod
    def of(cls, world, task: str | None = None) -> WorldScene:
        """From a ``sim_backend.world.World`` (and one of its tasks, if named and present)."""
        path: tuple[tuple[float, float], ...] = ()
        if task is not None and task in world.tasks:
            path = tuple((float(x), float(y)) for x, y in world.task(task).ideal_path)
        walls = tuple(tuple(float(v) for v in wall) for wall in world.walls)
        return cls(str(world.name), walls, path)  # type: ignore[arg-type]


def world_scene_from_meta(meta: Mapping[str, Any]) -> WorldScene | None:
    """The simulated world a session's metadata names (``robot.world``, ``task``), or None: a
    real robot, no world named, or a world file no longer found (nothing to draw then)."""
    robot = meta.get("robot") if isinstance(meta, Mapping) else None
    name = robot.get("world") if isinstance(robot, Mapping) else None
    if not isinstance(name, str) or not name:
        return None
    from sim_backend.world import World  # simulation only

    try:
        world = World.load(name)
    except ValueError:  # unknown name, or a map file moved or broken (WorldFileError)
        return None
    task = meta.get("task")
    return WorldScene.of(world, task if isinstance(task, str) else None)


def sonar_scan_ranges_m(sonar_ranges_in: Sequence[int]) -> list[float]:
    """LaserScan ranges from the robot centre, in order of angle; no echo is +inf."""
    return [math.inf if r >= NO_ECHO_IN else r * METRES_PER_INCH + SONAR_RING_RADIUS_M for r in sonar_ranges_in]


def sonar_angle_rad(sonar: int) -> float:
    """Bearing of sonar ``sonar`` in ``base_link`` (0 ahead, counter-clockwise)."""
    return sonar * SONAR_SPACING_RAD


def distance_to_si(value: float, unit: str) -> tuple[float, str]:
    """A monitor figure in SI where its unit allows (inches -> m, in/s -> m/s)."""
    if unit == "in":
        return value * METRES_PER_INCH, "m"
    if unit == "in/s":
        return value * METRES_PER_INCH, "m/s"
    return value, unit


def _stamp(time_ns: int) -> Timestamp:
    return Timestamp(time_ns // _NS, time_ns % _NS)


def _yaw(heading_rad: float) -> Quaternion:
    half = heading_rad / 2.0
    return Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half))


def _placement(x: float, y: float, heading_rad: float) -> tuple[Vector3, Quaternion]:
    """A planar pose's position and orientation, shared by its ``Pose`` and its transform."""
    return Vector3(x=x, y=y, z=0.0), _yaw(heading_rad)


def _pose(x: float, y: float, heading_rad: float) -> Pose:
    position, orientation = _placement(x, y, heading_rad)
    return Pose(position=position, orientation=orientation)


def _transform(stamp: Timestamp, parent: str, child: str, placement: tuple[Vector3, Quaternion]) -> FrameTransform:
    translation, rotation = placement
    return FrameTransform(
        timestamp=stamp, parent_frame_id=parent, child_frame_id=child, translation=translation, rotation=rotation
    )


#: One compact encoder for every JSON message: ``json.dumps`` with options builds a new one per call.
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def _json(record: dict) -> bytes:
    return _JSON.encode(record).encode()


def _finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def odometry_pose(state: ScoutState) -> tuple[float, float, float]:
    """(x m, y m, heading rad) in ``odom``."""
    return state.x_m, state.y_m, state.heading_rad


def _compose_world_odom(true_pose: Sequence[float], odom: tuple[float, float, float]) -> tuple[float, float, float]:
    """The pose of ``odom`` in ``world`` that puts ``base_link`` on ``base_link_true`` now."""
    tx, ty, th = (float(v) for v in true_pose)
    ox, oy, oh = odom
    heading = th - oh
    c, s = math.cos(heading), math.sin(heading)
    return tx - (c * ox - s * oy), ty - (s * ox + c * oy), heading


#: Event kinds (without the recorder's "safety." prefix) that stop the robot.
_STOPPING_KINDS = frozenset(
    {
        "bumper",
        "estop",
        "link_down",
        "link_lost",
        "link_stale",
        "source_error",
        "operator_stop",
        "latched",
        "teleop_refused",
    }
)
_QUIET_KINDS = frozenset({"command_timeout", "link_restored", "reset", "speed_clamped"})


def log_message(event: StepEvent, time_ns: int) -> Log:
    """One event as a ``foxglove.Log``: alerts and demonstration requests are warnings, stops
    errors, the rest information."""
    kind = event.kind.removeprefix("safety.")
    detail = dict(event.detail)
    if kind == "monitor_alert":
        text = str(detail.get("description") or detail.get("kind") or "monitor alert")
        request = detail.get("request_id")
        message = f"demonstration request {request}: {text}" if request else f"monitor alert: {text}"
        level = LogLevel.Warning
    else:
        reason = detail.get("reason") or detail.get("error")
        message = f"{kind}: {reason}" if reason else kind
        if detail and not reason:
            message += " " + json.dumps(detail, sort_keys=True, default=str)
        level = (
            LogLevel.Error
            if kind in _STOPPING_KINDS or "latch" in kind
            else (LogLevel.Info if kind in _QUIET_KINDS else LogLevel.Warning)
        )
    return Log(timestamp=_stamp(time_ns), level=level, message=message, name=f"scoutd.{kind}")


class _Trail:
    """The recent poses of one trail, each encoded once (as a ``poses`` entry of
    ``PosesInFrame``), and only when a trail is sent: while nobody watches, a step costs an
    append of three floats."""

    def __init__(self, length: int) -> None:
        self._waiting: deque[tuple[tuple[float, float, float], bytes | None]] = deque(maxlen=length)
        self._encoded: deque[bytes] = deque(maxlen=length)

    def append(self, pose: tuple[float, float, float], encoded: bytes | None = None) -> None:
        """Add a pose (x m, y m, heading rad); ``encoded``: its entry, if the step made one."""
        self._waiting.append((pose, encoded))

    def encoded_poses(self) -> bytes:
        """The ``poses`` field of the whole trail, oldest first."""
        while self._waiting:
            pose, encoded = self._waiting.popleft()
            self._encoded.append(encoded if encoded is not None else _pose_entry(_placement(*pose)))
        return b"".join(self._encoded)


def _pose_entry(placement: tuple[Vector3, Quaternion]) -> bytes:
    """A pose as field 3 of ``PoseInFrame``, which is also one entry of ``PosesInFrame.poses``."""
    position, orientation = placement
    return PoseInFrame(pose=Pose(position=position, orientation=orientation)).encode()


class StandardChannels:
    """The standard messages of a session, step by step (keeps the trail and the world anchor).

    ``trail_length``: how many recent poses ``/odom/path`` and ``/sim/true_path`` carry.
    ``trail_every``: send those trails every this many steps (every pose joins the trail
    still); each trail is the largest message of a step, and a viewer needs it far less often
    than the pose, which goes every step.
    ``bumper_every``: the bumper's message is the same on almost every step, so it goes when it
    changes and otherwise every this many steps (a viewer that subscribes late, or a plot,
    still gets it that often).

    Encoding is the live view's cost on every tick, so it is done in pieces: a protobuf message
    is the concatenation of its encoded fields, so the fields that never change (frame ids,
    the scan's geometry) are encoded once, each pose once (the pose message and the trails
    share it), the timestamp once per step, and a step encodes only what moved. The bytes are
    the SDK's own encoding of the whole message, field for field (tests/live/test_live_channels.py
    checks this).
    """

    def __init__(
        self, *, trail_length: int = DEFAULT_TRAIL_LENGTH, trail_every: int = 1, bumper_every: int = 1
    ) -> None:
        if not (isinstance(trail_length, int) and trail_length >= 1):
            raise ValueError(f"trail_length must be a whole number of poses >= 1, got {trail_length!r}")
        if not (isinstance(trail_every, int) and trail_every >= 1):
            raise ValueError(f"trail_every must be a whole number of steps >= 1, got {trail_every!r}")
        if not (isinstance(bumper_every, int) and bumper_every >= 1):
            raise ValueError(f"bumper_every must be a whole number of steps >= 1, got {bumper_every!r}")
        self._bumper_every = bumper_every
        self._trail_every = trail_every
        self._steps_with_state = 0
        self._trail = _Trail(trail_length)
        self._true_trail = _Trail(trail_length)
        self._world_odom: tuple[float, float, float] | None = None
        self._world_odom_parts: tuple[Vector3, Quaternion] | None = None
        self._bumper_key: tuple[int, bool] | None = None
        self._bumper_data = b""
        self._bumper_sent: tuple[tuple[int, bool] | None, int] = (None, 0)  # (key, step) last sent
        self._monitor_key: tuple | None = None
        self._monitor_tail = ""

    def step(
        self,
        time_ns: int,
        state: ScoutState | None,
        *,
        command: tuple[float, float] | None = None,
        source: str = "safety",
        latched: str | None = None,
        true_pose: Sequence[float] | None = None,
        events: Iterable[StepEvent] = (),
        monitor: MonitorReading | None = None,
        topics: Container[str] | None = None,
    ) -> list[StandardMessage]:
        """Every standard message of one step. ``command`` (right, left) in 0.1 in/s.

        ``topics``: encode only the messages of these topics (None: all). The trails and the
        world anchor advance whatever is asked, so a viewer that subscribes late still gets
        the whole recent path and the same frame tree.
        """
        out: list[StandardMessage] = []

        def wanted(topic: str) -> bool:
            return topics is None or topic in topics

        def add(topic: str, data: bytes) -> None:
            out.append(StandardMessage(topic, time_ns, data))

        stamp = _stamp(time_ns)
        if state is not None:
            odom = odometry_pose(state)
            true = None if true_pose is None else (float(true_pose[0]), float(true_pose[1]), float(true_pose[2]))
            if true is not None and self._world_odom is None:
                self._world_odom = _compose_world_odom(true, odom)
                wx, wy, wh = self._world_odom
                self._world_odom_parts = _placement(wx, wy, wh)
            step_index = self._steps_with_state
            send_trail = step_index % self._trail_every == 0
            self._steps_with_state += 1
            want_tf, want_pose = wanted(TOPIC_TF), wanted(TOPIC_POSE)
            want_path = send_trail and wanted(TOPIC_PATH)
            want_true_path = send_trail and true is not None and wanted(TOPIC_TRUE_PATH)
            want_scan = wanted(TOPIC_SCAN)
            # Field 1 of the scan, the pose and the trails is the timestamp: one encoding serves all.
            stamp_field = b""
            if want_scan or want_pose or want_path or want_true_path:
                stamp_field = PoseInFrame(timestamp=stamp).encode()
            placement = _placement(*odom) if want_tf or want_pose else None
            if want_tf and placement is not None:
                add(TOPIC_TF, self._frame_transforms(stamp, placement, true))
            if want_scan:
                ranges = LaserScan(ranges=sonar_scan_ranges_m(state.sonar_ranges_in)).encode()
                add(TOPIC_SCAN, stamp_field + _SCAN_GEOMETRY + ranges)
            pose_entry = None
            if want_pose and placement is not None:
                pose_entry = _pose_entry(placement)
                add(TOPIC_POSE, stamp_field + _POSE_FRAME_ID + pose_entry)
            self._trail.append(odom, pose_entry)
            if want_path:
                add(TOPIC_PATH, stamp_field + _PATH_FRAME_ID + self._trail.encoded_poses())
            if true is not None:
                self._true_trail.append(true)
                if want_true_path:
                    add(TOPIC_TRUE_PATH, stamp_field + _TRUE_PATH_FRAME_ID + self._true_trail.encoded_poses())
            if wanted(TOPIC_WHEELS):
                add(TOPIC_WHEELS, _wheels_json(state, command, source, latched))
            if wanted(TOPIC_BUMPER):
                data = self._bumper_json(state)
                sent_key, sent_index = self._bumper_sent
                if self._bumper_key != sent_key or step_index - sent_index >= self._bumper_every:
                    add(TOPIC_BUMPER, data)
                    self._bumper_sent = (self._bumper_key, step_index)
        if monitor is not None and wanted(TOPIC_MONITOR):
            out.append(self.monitor_message(time_ns, monitor))
        if wanted(TOPIC_LOG):
            out.extend(self.log_messages(time_ns, events))
        return out

    def follow(self, state: ScoutState | None, true_pose: Sequence[float] | None = None) -> None:
        """Take a step's poses into the trails without making its messages (the live view's
        ticks between two it sends); the step counts of ``trail_every`` and ``bumper_every``
        do not advance."""
        if state is None:
            return
        self._trail.append(odometry_pose(state))
        if true_pose is not None:
            self._true_trail.append((float(true_pose[0]), float(true_pose[1]), float(true_pose[2])))

    def _frame_transforms(
        self, stamp: Timestamp, odom: tuple[Vector3, Quaternion], true: tuple[float, float, float] | None
    ) -> bytes:
        transforms = [_transform(stamp, FRAME_ODOM, FRAME_BASE, odom)]
        if true is not None and self._world_odom_parts is not None:
            transforms.append(_transform(stamp, FRAME_WORLD, FRAME_ODOM, self._world_odom_parts))
            transforms.append(_transform(stamp, FRAME_WORLD, FRAME_BASE_TRUE, _placement(*true)))
        return FrameTransforms(transforms=transforms).encode()

    def _bumper_json(self, state: ScoutState) -> bytes:
        # The bumper is the same on almost every step: its message is made once per change.
        key = (state.bumper, state.emergency_stop)
        if key != self._bumper_key:
            zones = set(state.bumper_zones)
            self._bumper_data = _json(
                {
                    "pressed": bool(zones),
                    "zones": [i in zones for i in range(BUMPER_ZONES)],
                    "emergency_stop": state.emergency_stop,
                }
            )
            self._bumper_key = key
        return self._bumper_data

    def monitor_message(self, time_ns: int, monitor: MonitorReading) -> StandardMessage:
        # The sensors, the characteristic vector and the unit stay put for a session: they are
        # converted and written once, and a step writes the moving figures in front of them.
        key = (monitor.unit, monitor.key_sensors, monitor.characteristic_vector)
        if key != self._monitor_key:
            _, unit = distance_to_si(monitor.threshold, monitor.unit)
            tail = {
                "unit": unit,
                "key_sensors": list(monitor.key_sensors),
                "characteristic_vector": [distance_to_si(v, monitor.unit)[0] for v in monitor.characteristic_vector],
            }
            self._monitor_tail = _JSON.encode(tail)[1:]
            self._monitor_key = key
        distance = _finite_or_none(monitor.distance)
        head = {
            "distance": None if distance is None else distance_to_si(distance, monitor.unit)[0],
            "threshold": distance_to_si(monitor.threshold, monitor.unit)[0],
            "alerting": monitor.alerting,
            "alert": 1.0 if monitor.alerting else 0.0,
            "key_values": [distance_to_si(v, monitor.unit)[0] for v in monitor.key_values if math.isfinite(v)],
        }
        return StandardMessage(TOPIC_MONITOR, time_ns, (_JSON.encode(head)[:-1] + "," + self._monitor_tail).encode())

    @staticmethod
    def log_messages(time_ns: int, events: Iterable[StepEvent]) -> list[StandardMessage]:
        return [StandardMessage(TOPIC_LOG, time_ns, log_message(event, time_ns).encode()) for event in events]

    @staticmethod
    def scene(time_ns: int, world: WorldScene) -> StandardMessage:
        """The world's walls (grey) and the ideal path (green) as one static ``SceneUpdate``."""
        stamp = _stamp(time_ns)
        walls = [Point3(x=x, y=y, z=0.0) for x0, y0, x1, y1 in world.walls for x, y in ((x0, y0), (x1, y1))]
        lines = [
            LinePrimitive(
                type=LinePrimitiveLineType.LineList,
                pose=_pose(0.0, 0.0, 0.0),
                thickness=0.03,
                points=walls,
                color=Color(r=0.6, g=0.6, b=0.6, a=1.0),
            )
        ]
        if world.ideal_path:
            lines.append(
                LinePrimitive(
                    type=LinePrimitiveLineType.LineStrip,
                    pose=_pose(0.0, 0.0, 0.0),
                    thickness=0.02,
                    points=[Point3(x=x, y=y, z=0.0) for x, y in world.ideal_path],
                    color=Color(r=0.2, g=0.8, b=0.3, a=1.0),
                )
            )
        entity = SceneEntity(timestamp=stamp, frame_id=FRAME_WORLD, id=f"world/{world.name}", lines=lines)
        return StandardMessage(TOPIC_WORLD, time_ns, SceneUpdate(entities=[entity]).encode())


def _wheels_json(state: ScoutState, command: tuple[float, float] | None, source: str, latched: str | None) -> bytes:
    right, left = command if command is not None else (0.0, 0.0)
    linear, angular = wheels_to_twist(state.right_wheel_speed, state.left_wheel_speed)
    return _json(
        {
            "command_right_m_s": tenth_inches_to_m(right),
            "command_left_m_s": tenth_inches_to_m(left),
            "speed_right_m_s": tenth_inches_to_m(state.right_wheel_speed),
            "speed_left_m_s": tenth_inches_to_m(state.left_wheel_speed),
            "linear_m_s": linear,
            "angular_rad_s": angular,
            "source": source,
            "latched": latched,
        }
    )


#: The fields of the moving messages that never change, encoded once (see StandardChannels).
_SCAN_GEOMETRY = LaserScan(
    frame_id=FRAME_BASE,
    pose=_pose(0.0, 0.0, 0.0),
    start_angle=0.0,
    end_angle=sonar_angle_rad(SONAR_COUNT - 1),
).encode()
_POSE_FRAME_ID = PoseInFrame(frame_id=FRAME_ODOM).encode()
_PATH_FRAME_ID = PosesInFrame(frame_id=FRAME_ODOM).encode()
_TRUE_PATH_FRAME_ID = PosesInFrame(frame_id=FRAME_WORLD).encode()


def monitor_reading(monitor) -> MonitorReading | None:
    """What an ``OnlineMonitor`` saw at its last update (None before the first)."""
    if monitor is None or monitor.last_distance is None:
        return None
    return MonitorReading(
        distance=float(monitor.last_distance),
        threshold=float(monitor.threshold),
        alerting=bool(monitor.alerting),
        unit=str(monitor.distance_unit),
        key_sensors=tuple(monitor.key_indices),
        key_values=tuple(float(v) for v in monitor.last_key_values),
        characteristic_vector=tuple(float(v) for v in monitor.characteristic_vector),
    )
