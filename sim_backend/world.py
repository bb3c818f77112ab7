"""The simulated robot's world: wall segments in a plane, start poses and ideal task paths.

Owns: loading and validating world map files, and the exact geometry every simulated sensor
and the body's collision check rely on (cone echoes, distance to walls, distance to a task's
ideal path). Must never: know about the wire protocol, time, the robot's firmware or the
runtime; it is pure geometry over numpy arrays.

Map file format (JSON, lengths in metres, angles in degrees counter-clockwise from +x)::

    {
      "name": "straight-wall",
      "description": "one line saying what the world is for",
      "walls": [[x1, y1, x2, y2], ...],            # each a segment of non-zero length
      "echo_probability": [p, ...],                # optional, one per wall, 0 < p <= 1:
                                                     # the chance a firing gets that wall's echo
                                                     # (weak reflectors); default 1 for all
      "start": {"x": 0.6, "y": -0.6, "heading_deg": 0.0},
      "tasks": {                                     # may be {}; a task only where it fits
        "wall-follow-left": {
          "ideal_path": [[x, y], ...],               # polyline, at least two points;
                                                     # closed when first == last
          "start": {"x": ..., "y": ..., "heading_deg": ...}
        },
        "midline": {...}
      }
    }

Shipped worlds live in ``sim_backend/worlds/<name>.json``; ``World.load`` takes either such a
name or a path to a file of the same format.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

WORLDS_DIR = Path(__file__).resolve().parent / "worlds"

#: Segments shorter than this are rejected as degenerate (a typo, not a wall).
MIN_WALL_LENGTH_M = 1e-6


class Pose(NamedTuple):
    """A planar pose: x and y in metres, heading in radians counter-clockwise from +x."""

    x: float
    y: float
    heading: float


class WorldFileError(ValueError):
    """A world map file is missing, unreadable, or does not follow the documented format."""


def wrap_angle(angle_rad: float) -> float:
    """Angle folded into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class PathGeometry:
    """An ideal path polyline with arc length, projection and lateral offsets (left positive)."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.asarray(points, dtype=float)
        self.closed = bool(np.allclose(self.points[0], self.points[-1]))
        self.starts = self.points[:-1]
        self.alongs = self.points[1:] - self.starts
        self.seg_lengths = np.hypot(self.alongs[:, 0], self.alongs[:, 1])
        self.cum = np.concatenate(([0.0], np.cumsum(self.seg_lengths)))
        self.length = float(self.cum[-1])
        self.headings = np.arctan2(self.alongs[:, 1], self.alongs[:, 0])

    def project(self, x: float, y: float) -> tuple[float, float, float]:
        """(arc length, signed lateral offset, path heading) of the nearest path point."""
        rel = np.array([x, y]) - self.starts
        t = np.clip(np.einsum("ij,ij->i", rel, self.alongs) / self.seg_lengths**2, 0.0, 1.0)
        feet = self.starts + t[:, None] * self.alongs
        distances = np.hypot(feet[:, 0] - x, feet[:, 1] - y)
        k = int(np.argmin(distances))
        cross = self.alongs[k, 0] * (y - feet[k, 1]) - self.alongs[k, 1] * (x - feet[k, 0])
        return (
            float(self.cum[k] + t[k] * self.seg_lengths[k]),
            math.copysign(float(distances[k]), cross),
            float(self.headings[k]),
        )

    def _segment_at(self, s: float) -> tuple[int, float]:
        s = s % self.length if self.closed else min(max(s, 0.0), self.length)
        k = min(int(np.searchsorted(self.cum, s, side="right")) - 1, len(self.seg_lengths) - 1)
        return k, s

    def point_at(self, s: float) -> np.ndarray:
        k, s = self._segment_at(s)
        return self.starts[k] + (s - self.cum[k]) / self.seg_lengths[k] * self.alongs[k]

    def heading_at(self, s: float) -> float:
        return float(self.headings[self._segment_at(s)[0]])


def available_worlds() -> list[str]:
    """Names of the worlds shipped with the simulator, sorted."""
    return sorted(path.stem for path in WORLDS_DIR.glob("*.json"))


@dataclass(frozen=True)
class TaskPath:
    """A task's ideal path (an (M, 2) polyline) and the pose a demonstration starts from."""

    ideal_path: np.ndarray
    start: Pose

    @property
    def closed(self) -> bool:
        return bool(np.allclose(self.ideal_path[0], self.ideal_path[-1]))


class World:
    """Walls, a start pose and task paths; immutable once built."""

    def __init__(
        self,
        name: str,
        walls: np.ndarray,
        start: Pose,
        tasks: dict[str, TaskPath] | None = None,
        description: str = "",
        echo_probability: np.ndarray | None = None,
    ) -> None:
        walls = np.asarray(walls, dtype=float).reshape(-1, 4)
        lengths = np.hypot(walls[:, 2] - walls[:, 0], walls[:, 3] - walls[:, 1])
        bad = np.flatnonzero(~(lengths >= MIN_WALL_LENGTH_M))
        if bad.size:
            raise WorldFileError(f"world {name!r}: walls[{int(bad[0])}] has zero length; give two distinct end points")
        walls.setflags(write=False)
        echo = np.ones(walls.shape[0]) if echo_probability is None else np.asarray(echo_probability, dtype=float)
        if echo.shape != (walls.shape[0],) or not np.all((echo > 0.0) & (echo <= 1.0)):
            raise WorldFileError(
                f"world {name!r}: echo_probability needs one number in (0, 1] per wall ({walls.shape[0]} walls)"
            )
        echo.setflags(write=False)
        #: Per wall, the chance that one firing gets its echo (1 = a good reflector).
        self.echo_probability = echo
        self.name = name
        self.description = description
        self.walls = walls
        self.start = start
        self.tasks = dict(tasks or {})

    # ----------------------------------------------------------------------------- loading

    @classmethod
    def load(cls, name_or_path: str | Path) -> World:
        """Load a shipped world by name (e.g. ``"straight-wall"``) or a map file by path.

        Raises:
            ValueError: the name is neither a shipped world nor an existing file (the message
                lists the shipped names).
            WorldFileError: the file is not valid JSON or breaks the documented format.
        """
        text = str(name_or_path)
        shipped = WORLDS_DIR / f"{text}.json"
        if text in available_worlds():
            path = shipped
        elif Path(text).is_file():
            path = Path(text)
        elif "/" in text or text.endswith(".json"):
            raise ValueError(
                f"world map {text!r}: no such file; check the path, or use a shipped world: "
                + ", ".join(available_worlds())
            )
        else:
            raise ValueError(
                f"unknown world {text!r}: give a map file path or one of the shipped worlds: "
                + ", ".join(available_worlds())
            )
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise WorldFileError(f"{path}: not a world map (not UTF-8 text); give a world's JSON map file") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise WorldFileError(f"{path}: cannot read world map ({exc})") from exc
        return cls.from_dict(document, source=str(path))

    @classmethod
    def from_dict(cls, document: object, *, source: str = "<dict>") -> World:
        """Build a world from a parsed map document; errors name ``source`` and the key."""
        if not isinstance(document, dict):
            raise WorldFileError(f"{source}: a world map must be a JSON object")
        for key in ("name", "walls", "start"):
            if key not in document:
                raise WorldFileError(f"{source}: missing key {key!r}")
        name = document["name"]
        if not isinstance(name, str) or not name:
            raise WorldFileError(f"{source}: 'name' must be a non-empty string")
        walls = _parse_walls(document["walls"], source)
        start = _parse_pose(document["start"], source, "start")
        raw_tasks = document.get("tasks", {})
        if not isinstance(raw_tasks, dict):
            raise WorldFileError(f"{source}: 'tasks' must be an object of task name -> task")
        tasks = {task: _parse_task(entry, source, f"tasks.{task}") for task, entry in raw_tasks.items()}
        description = document.get("description", "")
        if not isinstance(description, str):
            raise WorldFileError(f"{source}: 'description' must be a string")
        echo = _parse_echo_probability(document.get("echo_probability"), len(walls), source)
        try:
            return cls(name, walls, start, tasks, description, echo)
        except WorldFileError as exc:
            raise WorldFileError(f"{source}: {exc}") from None

    # ----------------------------------------------------------------------------- tasks

    def task(self, task: str) -> TaskPath:
        """The named task; ValueError listing this world's tasks when it has no such task."""
        try:
            return self.tasks[task]
        except KeyError:
            offered = ", ".join(sorted(self.tasks)) or "none"
            raise ValueError(f"world {self.name!r} has no task {task!r}; its tasks: {offered}") from None

    def task_start(self, task: str) -> Pose:
        return self.task(task).start

    def along_ideal_path(self, task: str, x: float, y: float) -> float:
        """Arc length (m) along the task's ideal path of the point nearest (x, y)."""
        return PathGeometry(self.task(task).ideal_path).project(x, y)[0]

    def distance_to_ideal_path(self, task: str, x: float, y: float) -> float:
        """Shortest distance (m) from (x, y) to the task's ideal path polyline."""
        path = self.task(task).ideal_path
        return float(np.min(_point_segment_distances(x, y, np.hstack((path[:-1], path[1:])))))

    # ----------------------------------------------------------------------------- geometry

    def distances_to_walls(self, x: float, y: float) -> np.ndarray:
        """Distance (m) from (x, y) to every wall, shape (N,)."""
        return _point_segment_distances(x, y, self.walls)

    def nearest_wall_points(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """Closest point on every wall to (x, y) as an (N, 2) array, and the distances (N,)."""
        return _closest_points(x, y, self.walls)

    def nearest_echo_m(
        self, x: float, y: float, bearing_rad: float, half_angle_rad: float, max_range_m: float
    ) -> float:
        """Distance from (x, y) to the nearest wall point inside a cone, or ``math.inf``.

        The cone opens around ``bearing_rad`` by ``half_angle_rad`` either side (0 < half
        angle < pi/2); points farther than ``max_range_m`` do not count.
        """
        echoes = self.echoes_in_cone_m(x, y, bearing_rad, half_angle_rad, max_range_m)
        return float(echoes.min()) if echoes.size else math.inf

    def echoes_in_cone_m(
        self, x: float, y: float, bearing_rad: float, half_angle_rad: float, max_range_m: float
    ) -> np.ndarray:
        """Per wall, the distance to its nearest point inside the cone (``inf`` where it has none
        or it lies beyond ``max_range_m``), shape (N,); see :meth:`nearest_echo_m`."""
        if not 0.0 < half_angle_rad < math.pi / 2:
            raise ValueError(f"half_angle_rad must lie in (0, pi/2), got {half_angle_rad}")
        echoes = np.full(self.walls.shape[0], math.inf)
        if self.walls.shape[0] == 0:
            return echoes
        a = self.walls[:, 0:2] - (x, y)
        d = self.walls[:, 2:4] - self.walls[:, 0:2]
        # The cone is the intersection of two half-planes through the apex, so clipping each
        # segment against both (Liang-Barsky style) leaves the one sub-segment inside it.
        lo = np.zeros(len(a))
        hi = np.ones(len(a))
        inside = np.ones(len(a), dtype=bool)
        for edge_angle, sign in ((bearing_rad - half_angle_rad, 1.0), (bearing_rad + half_angle_rad, -1.0)):
            ex, ey = math.cos(edge_angle), math.sin(edge_angle)
            # f(t) = sign * cross(edge, a + t d) >= 0 keeps the side of the edge facing the bearing.
            f0 = sign * (ex * a[:, 1] - ey * a[:, 0])
            df = sign * (ex * d[:, 1] - ey * d[:, 0])
            with np.errstate(divide="ignore", invalid="ignore"):
                t_cross = -f0 / df
            rising = df > 0
            falling = df < 0
            lo = np.where(rising, np.maximum(lo, t_cross), lo)
            hi = np.where(falling, np.minimum(hi, t_cross), hi)
            inside &= ~((df == 0) & (f0 < 0))
        inside &= lo <= hi
        if not inside.any():
            return echoes
        a, d, lo, hi = a[inside], d[inside], lo[inside], hi[inside]
        t_nearest = np.clip(-np.einsum("ij,ij->i", a, d) / np.einsum("ij,ij->i", d, d), lo, hi)
        points = a + t_nearest[:, None] * d
        nearest = np.hypot(points[:, 0], points[:, 1])
        echoes[inside] = np.where(nearest <= max_range_m, nearest, math.inf)
        return echoes


# --------------------------------------------------------------------------------- helpers


def _closest_points(x: float, y: float, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    start = segments[:, 0:2]
    along = segments[:, 2:4] - start
    # Segments are validated to have length, so the projection never divides by zero.
    t = np.einsum("ij,ij->i", np.array([x, y]) - start, along) / np.einsum("ij,ij->i", along, along)
    closest = start + np.clip(t, 0.0, 1.0)[:, None] * along
    return closest, np.hypot(closest[:, 0] - x, closest[:, 1] - y)


def _point_segment_distances(x: float, y: float, segments: np.ndarray) -> np.ndarray:
    return _closest_points(x, y, segments)[1]


def _finite_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _parse_walls(raw: object, source: str) -> np.ndarray:
    if not isinstance(raw, list):
        raise WorldFileError(f"{source}: 'walls' must be a list of [x1, y1, x2, y2] segments")
    for index, wall in enumerate(raw):
        if not (isinstance(wall, list) and len(wall) == 4 and all(_finite_number(v) for v in wall)):
            raise WorldFileError(f"{source}: walls[{index}] must be four finite numbers [x1, y1, x2, y2]")
        if math.hypot(wall[2] - wall[0], wall[3] - wall[1]) < MIN_WALL_LENGTH_M:
            raise WorldFileError(f"{source}: walls[{index}] has zero length; give two distinct end points")
    return np.array(raw, dtype=float).reshape(-1, 4)


def _parse_echo_probability(raw: object, walls: int, source: str) -> np.ndarray | None:
    if raw is None:
        return None
    if not (isinstance(raw, list) and len(raw) == walls and all(_finite_number(v) and 0.0 < v <= 1.0 for v in raw)):
        raise WorldFileError(
            f"{source}: 'echo_probability' must list one number in (0, 1] per wall "
            f"({walls} walls), e.g. 1 for a good reflector and 0.3 for a weak one"
        )
    return np.array(raw, dtype=float)


def _parse_pose(raw: object, source: str, key: str) -> Pose:
    if not isinstance(raw, dict):
        raise WorldFileError(f"{source}: {key!r} must be an object with x, y and heading_deg")
    for field_name in ("x", "y", "heading_deg"):
        if field_name not in raw:
            raise WorldFileError(f"{source}: missing key '{key}.{field_name}'")
        if not _finite_number(raw[field_name]):
            raise WorldFileError(f"{source}: '{key}.{field_name}' must be a finite number")
    return Pose(float(raw["x"]), float(raw["y"]), wrap_angle(math.radians(raw["heading_deg"])))


def _parse_task(raw: object, source: str, key: str) -> TaskPath:
    if not isinstance(raw, dict):
        raise WorldFileError(f"{source}: {key!r} must be an object with ideal_path and start")
    for field_name in ("ideal_path", "start"):
        if field_name not in raw:
            raise WorldFileError(f"{source}: missing key '{key}.{field_name}'")
    path = raw["ideal_path"]
    if not (isinstance(path, list) and len(path) >= 2):
        raise WorldFileError(f"{source}: '{key}.ideal_path' must be a list of at least two [x, y] points")
    for index, point in enumerate(path):
        if not (isinstance(point, list) and len(point) == 2 and all(_finite_number(v) for v in point)):
            raise WorldFileError(f"{source}: '{key}.ideal_path[{index}]' must be two finite numbers [x, y]")
    points = np.array(path, dtype=float)
    steps = np.hypot(*np.diff(points, axis=0).T)
    if np.any(steps < MIN_WALL_LENGTH_M):
        index = int(np.flatnonzero(steps < MIN_WALL_LENGTH_M)[0])
        raise WorldFileError(f"{source}: '{key}.ideal_path[{index + 1}]' repeats the point before it")
    points.setflags(write=False)
    return TaskPath(points, _parse_pose(raw["start"], source, f"{key}.start"))
