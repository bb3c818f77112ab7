"""Sensor views: the "sensors" the characteristic-vector method looks at.

Owns: turning raw sonar ranges (inches, 255 = no echo) into a (T, S) matrix of named sensors
(``raw``, ``pairs``, ``rates`` and "+"-compositions of them, chosen by ``make_view``), and
flagging sensors that cannot carry information (a sonar that never gets an echo, or one that is
exactly constant because it is switched off). Must never: read files, keep state between calls,
or look at the demonstrator's ground-truth labels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations

import numpy as np

from scoutd.learning.dataset import SONAR_COUNT, DemoArrays
from scoutd.learning.errors import LearningError

NO_ECHO_IN = 255.0
#: Sonars used by the pair view and as the policy's base inputs: every other transducer,
#: 45 degrees apart (0 straight ahead, counter-clockwise).
EVERY_OTHER_SONAR = tuple(range(0, SONAR_COUNT, 2))


@dataclass(frozen=True)
class InformativeRule:
    """When a sonar is judged to carry no information.

    no_echo_fraction: a sonar whose readings are at ``no_echo_in`` for at least this fraction
        of the steps is uninformative (it sees nothing; its tiny deviation is an artefact).
    constant_tol_in: a sonar whose peak-to-peak range is at most this is uninformative
        (0.0 = exactly constant, e.g. switched off and holding its last value).
    derived: "any" excludes a derived sensor when any sonar it depends on is uninformative
        (a difference against the 255 sentinel is a sentinel, not a measurement); "all"
        excludes it only when every sonar it depends on is.
    """

    no_echo_in: float = NO_ECHO_IN
    no_echo_fraction: float = 0.95
    constant_tol_in: float = 0.0
    derived: str = "any"

    def __post_init__(self) -> None:
        if not 0.0 < self.no_echo_fraction <= 1.0:
            raise LearningError(f"no_echo_fraction must be in (0, 1], got {self.no_echo_fraction}")
        if self.constant_tol_in < 0.0:
            raise LearningError(f"constant_tol_in must be >= 0, got {self.constant_tol_in}")
        if self.derived not in ("any", "all"):
            raise LearningError(f"derived must be 'any' or 'all', got {self.derived!r}")

    def uninformative_sonars(self, sonar_in: np.ndarray) -> tuple[np.ndarray, list[str]]:
        """Per sonar: True when it carries no information, with a reason string each."""
        no_echo = np.mean(sonar_in >= self.no_echo_in, axis=0) >= self.no_echo_fraction
        constant = np.ptp(sonar_in, axis=0) <= self.constant_tol_in
        reasons = []
        for i in range(sonar_in.shape[1]):
            if no_echo[i]:
                reasons.append(f"no echo ({self.no_echo_in:g}) on >= {self.no_echo_fraction:.0%} of steps")
            elif constant[i]:
                reasons.append("constant readings (switched off?)")
            else:
                reasons.append("")
        return no_echo | constant, reasons


@dataclass(frozen=True)
class ViewReadings:
    """A view applied to a demonstration: values plus what each sensor is made of."""

    view: str
    sensor_names: tuple[str, ...]
    values: np.ndarray  # (T, S) float64
    sources: tuple[tuple[int, ...], ...]  # sonar indices each sensor depends on
    uninformative: np.ndarray  # (S,) bool
    uninformative_reasons: tuple[str, ...] = field(default=())

    @property
    def sensor_count(self) -> int:
        return len(self.sensor_names)


def _check_sonar(sonar_in: np.ndarray) -> np.ndarray:
    sonar_in = np.asarray(sonar_in, dtype=np.float64)
    if sonar_in.ndim != 2 or sonar_in.shape[1] != SONAR_COUNT:
        raise LearningError(f"sonar readings must be (steps, {SONAR_COUNT}) in inches, got shape {sonar_in.shape}")
    return sonar_in


class _Component:
    """One named family of sensors computed from the sonar ring."""

    name = ""

    def sensor_names(self) -> tuple[str, ...]:
        raise NotImplementedError

    def sources(self) -> tuple[tuple[int, ...], ...]:
        raise NotImplementedError

    def compute(self, sonar_in: np.ndarray, t: np.ndarray, episode: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def uninformative(self, bad_sonar: np.ndarray, derived: str) -> np.ndarray:
        """Per sensor: True when the sonars it is made of cannot inform it (``InformativeRule.derived``)."""
        combine = np.any if derived == "any" else np.all
        return np.array([bool(combine(bad_sonar[list(src)])) for src in self.sources()], dtype=bool)

    def sentinel_steps(self, no_echo: np.ndarray, derived: str) -> np.ndarray:
        """(T, S): per step and sensor, True when the value is made of no-echo sentinels rather
        than measured (``no_echo`` is (T, 16): the sonar read nothing at that step). The
        per-step counterpart of ``uninformative``, with the same rule of combination."""
        combine = np.any if derived == "any" else np.all
        return np.stack([combine(no_echo[:, list(src)], axis=1) for src in self.sources()], axis=1)


class _Raw(_Component):
    name = "raw"

    def sensor_names(self):
        return tuple(f"sonar_{i}" for i in range(SONAR_COUNT))

    def sources(self):
        return tuple((i,) for i in range(SONAR_COUNT))

    def compute(self, sonar_in, t, episode):
        return sonar_in.copy()


_PAIRS = tuple(combinations(EVERY_OTHER_SONAR, 2))


class _Pairs(_Component):
    """Differences between every pair of every other sonar (28): midline traversal (§3.2)."""

    name = "pairs"

    def sensor_names(self):
        return tuple(f"sonar_{a}-sonar_{b}" for a, b in _PAIRS)

    def sources(self):
        return _PAIRS

    def compute(self, sonar_in, t, episode):
        first = np.array([a for a, _ in _PAIRS])
        second = np.array([b for _, b in _PAIRS])
        return sonar_in[:, first] - sonar_in[:, second]


class _Rates(_Component):
    """Rate of change of each sonar, inches per second, never across an episode boundary.

    Backward difference at every step but the first of an episode, which takes the forward
    difference of its episode (the best estimate it has); a one-step episode has rate 0.
    """

    name = "rates"

    def sensor_names(self):
        return tuple(f"rate_sonar_{i}" for i in range(SONAR_COUNT))

    def sources(self):
        return tuple((i,) for i in range(SONAR_COUNT))

    def compute(self, sonar_in, t, episode):
        steps = sonar_in.shape[0]
        rates = np.zeros_like(sonar_in)
        if steps < 2:
            return rates
        dt = np.diff(t)
        same = episode[1:] == episode[:-1]
        if np.any(dt[same] <= 0.0):
            bad = int(np.flatnonzero(same & (dt <= 0.0))[0]) + 1
            raise LearningError(
                f"time does not increase at step {bad} (t={t[bad]:.6g} s): the rates view needs "
                "strictly increasing timestamps within each episode"
            )
        safe_dt = np.where(same, dt, 1.0)[:, None]
        backward = (sonar_in[1:] - sonar_in[:-1]) / safe_dt
        rates[1:][same] = backward[same]
        # Step i starts an episode when i == 0 or episode changed; its forward difference is
        # backward[i] provided steps i and i+1 share the episode.
        starts = np.concatenate(([0], np.flatnonzero(~same) + 1))
        has_next = starts < steps - 1
        has_next[has_next] &= same[starts[has_next]]
        rates[starts[has_next]] = backward[starts[has_next]]
        return rates


#: Half-width of a nearest-echo arc, in sonars: three beams 22.5 degrees apart span 45 degrees,
#: and the nearest echo over them stays within 2 % of the perpendicular range to a surface beside
#: the robot for any heading within +-34 degrees (repositionings set 20-50 degrees).
NEAREST_HALF_WIDTH = 1


def _arc(sonar: int) -> tuple[int, ...]:
    return tuple((sonar + k) % SONAR_COUNT for k in range(-NEAREST_HALF_WIDTH, NEAREST_HALF_WIDTH + 1))


def _nearest_ranges(sonar_in: np.ndarray, sonars) -> np.ndarray:
    """(T, len(sonars)) smallest range over the arc of each given sonar (ring order wraps).

    The minimum is taken over the ring shifted by each offset of the arc, on a sonar-major copy
    (no (T, 16, arc) gather), and is returned column-major: the layout in which the filter reads
    one sensor's steps at a time.
    """
    h = NEAREST_HALF_WIDTH
    by_sonar = sonar_in.T
    ring = np.empty((SONAR_COUNT + 2 * h, sonar_in.shape[0]), dtype=sonar_in.dtype)
    ring[h : h + SONAR_COUNT] = by_sonar
    ring[:h] = by_sonar[SONAR_COUNT - h :]
    ring[h + SONAR_COUNT :] = by_sonar[:h]
    nearest = ring[:SONAR_COUNT].copy()
    for shift in range(1, 2 * h + 1):
        np.minimum(nearest, ring[shift : shift + SONAR_COUNT], out=nearest)
    sonars = list(sonars)
    return nearest.T if sonars == list(range(SONAR_COUNT)) else nearest[sonars].T


class _Nearest(_Component):
    """Nearest echo over each sonar's arc of three beams (+-22.5 degrees), inches.

    A single beam reads a wall at 1/cos of the heading error, so its range grows while the
    robot merely turns; the nearest echo over the arc stays within 2 % of the perpendicular
    range to the wall for any heading within +-34 degrees, and is refreshed by three
    transducers instead of one. A beam that sees nothing (255) does not matter unless the whole arc sees nothing, so
    a sensor is uninformative only when every sonar of its arc is.
    """

    name = "nearest"

    def sensor_names(self):
        return tuple(f"nearest_{i}" for i in range(SONAR_COUNT))

    def sources(self):
        return tuple(_arc(i) for i in range(SONAR_COUNT))

    def compute(self, sonar_in, t, episode):
        return _nearest_ranges(sonar_in, range(SONAR_COUNT))

    def uninformative(self, bad_sonar, derived):
        return np.array([bool(np.all(bad_sonar[list(src)])) for src in self.sources()], dtype=bool)

    def sentinel_steps(self, no_echo, derived):
        return np.stack([no_echo[:, list(src)].all(axis=1) for src in self.sources()], axis=1)


#: Opposite pairs of every other sonar (180 degrees apart): the two arcs of a pair share no
#: beam and look at the two sides of a corridor. Pairs of nearer arcs were tried: overlapping
#: arcs often report the same echo (a "perfectly consistent" zero difference that says
#: nothing), and disjoint arcs 135 degrees apart won the key sensor in the hallway with a
#: rear-against-front-right difference that filtered at F1 ~0.6 (docs/learning.md).
_OPPOSITE_PAIRS = tuple((a, a + SONAR_COUNT // 2) for a in EVERY_OTHER_SONAR if a < SONAR_COUNT // 2)


class _Opposite(_Component):
    """Differences of the nearest echoes on opposite sides (4): ``pairs`` made insensitive to
    the robot's heading, e.g. left minus right range for the midline."""

    name = "opposite"

    def sensor_names(self):
        return tuple(f"nearest_{a}-nearest_{b}" for a, b in _OPPOSITE_PAIRS)

    def sources(self):
        return tuple(tuple(sorted(set(_arc(a)) | set(_arc(b)))) for a, b in _OPPOSITE_PAIRS)

    def compute(self, sonar_in, t, episode):
        near = _nearest_ranges(sonar_in, EVERY_OTHER_SONAR)
        column = {sonar: n for n, sonar in enumerate(EVERY_OTHER_SONAR)}
        first = np.array([column[a] for a, _ in _OPPOSITE_PAIRS])
        second = np.array([column[b] for _, b in _OPPOSITE_PAIRS])
        return near[:, first] - near[:, second]

    def uninformative(self, bad_sonar, derived):
        # The difference needs both ranges: unformed when either arc sees nothing at all.
        blind = {i: bool(np.all(bad_sonar[list(_arc(i))])) for i in EVERY_OTHER_SONAR}
        return np.array([blind[a] or blind[b] for a, b in _OPPOSITE_PAIRS], dtype=bool)

    def sentinel_steps(self, no_echo, derived):
        blind = {i: no_echo[:, list(_arc(i))].all(axis=1) for i in EVERY_OTHER_SONAR}
        return np.stack([blind[a] | blind[b] for a, b in _OPPOSITE_PAIRS], axis=1)


_COMPONENTS: dict[str, type[_Component]] = {
    "raw": _Raw,
    "pairs": _Pairs,
    "rates": _Rates,
    "nearest": _Nearest,
    "opposite": _Opposite,
}
VIEW_NAMES = tuple(_COMPONENTS)
#: Components whose sensors are ranges or differences of ranges, in inches.
RANGE_COMPONENTS = frozenset({"raw", "pairs", "nearest", "opposite"})


def view_unit(spec: str) -> str:
    """Unit of a view's sensors: "in" for ranges and their differences, "in/s" for rates, and
    "view units" for a composition that mixes them."""
    parts = {p.strip() for p in str(spec).split("+")}
    return "in" if parts <= RANGE_COMPONENTS else "in/s" if parts == {"rates"} else "view units"


class View:
    """A composition of components, e.g. ``raw+pairs``; apply with ``compute`` or ``__call__``."""

    def __init__(self, components: list[_Component], rule: InformativeRule | None = None):
        self._components = components
        self.rule = rule or InformativeRule()
        self.name = "+".join(c.name for c in components)

    @property
    def sensor_names(self) -> tuple[str, ...]:
        return tuple(n for c in self._components for n in c.sensor_names())

    @property
    def sources(self) -> tuple[tuple[int, ...], ...]:
        return tuple(s for c in self._components for s in c.sources())

    def compute(
        self, sonar_in: np.ndarray, t: np.ndarray | None = None, episode: np.ndarray | None = None
    ) -> np.ndarray:
        """(T, S) sensor matrix from (T, 16) sonar ranges in inches.

        ``t`` (seconds) and ``episode`` are needed only by time-based components; without
        them one episode sampled at 1 s is assumed.
        """
        sonar_in = _check_sonar(sonar_in)
        steps = sonar_in.shape[0]
        t = np.arange(steps, dtype=np.float64) if t is None else np.asarray(t, dtype=np.float64)
        episode = np.zeros(steps, dtype=np.int64) if episode is None else np.asarray(episode)
        return np.concatenate([c.compute(sonar_in, t, episode) for c in self._components], axis=1)

    def sentinel_shares(self, sonar_in: np.ndarray) -> np.ndarray:
        """Per sensor of this view: the share of steps whose value is made of no-echo sentinels
        (``_Component.sentinel_steps``) rather than measured."""
        no_echo = _check_sonar(sonar_in) >= self.rule.no_echo_in
        return np.concatenate([c.sentinel_steps(no_echo, self.rule.derived) for c in self._components], axis=1).mean(
            axis=0
        )

    def uninformative(self, sonar_in: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """Per sensor of this view: excluded from key sensors, with the reason."""
        sonar_in = _check_sonar(sonar_in)
        bad_sonar, sonar_reasons = self.rule.uninformative_sonars(sonar_in)
        flags = np.concatenate([c.uninformative(bad_sonar, self.rule.derived) for c in self._components])
        reasons = tuple(
            "; ".join(f"sonar_{i}: {sonar_reasons[i]}" for i in src if bad_sonar[i]) if flagged else ""
            for src, flagged in zip(self.sources, flags, strict=True)
        )
        # Judged per step as well: two sonars that each see nothing on 92 % of the steps, at
        # different times, pass one by one, yet their difference may be a sentinel at every step
        # (seen after the improve loop appended the interventions of a turn round a wall's end:
        # sonar_10-sonar_14 won the key sensor with a "consistent" 0 of 255 - 255).
        if sonar_in.shape[0]:
            shares = self.sentinel_shares(sonar_in)
            sentinel = shares >= self.rule.no_echo_fraction
            reasons = tuple(
                r or (f"made of no-echo ({self.rule.no_echo_in:g}) readings on {share:.0%} of steps" if joint else "")
                for r, joint, share in zip(reasons, sentinel & ~flags, shares, strict=True)
            )
            flags = flags | sentinel
        return flags, reasons

    def __call__(self, demo: DemoArrays) -> ViewReadings:
        values = self.compute(demo.sonar_in, demo.t, demo.episode)
        flags, reasons = self.uninformative(demo.sonar_in)
        # A derived series that is exactly constant says nothing either (e.g. two switched-off
        # sonars holding equal values would pass the per-sonar test under derived="all").
        if values.shape[0]:
            flags = flags | (np.ptp(values, axis=0) <= self.rule.constant_tol_in)
            reasons = tuple(r or ("constant series" if f else "") for r, f in zip(reasons, flags, strict=True))
        return ViewReadings(self.name, self.sensor_names, values, self.sources, flags, reasons)


def make_view(spec: str, rule: InformativeRule | None = None) -> View:
    """View from a name such as ``"raw"``, ``"pairs"`` or ``"raw+pairs"``.

    Raises:
        LearningError: an unknown or repeated component name.
    """
    parts = [p.strip() for p in str(spec).split("+")]
    unknown = [p for p in parts if p not in _COMPONENTS]
    if not parts or unknown:
        raise LearningError(
            f"unknown sensor view {spec!r}: use one of {', '.join(VIEW_NAMES)} or a '+' composition such as 'raw+pairs'"
        )
    if len(set(parts)) != len(parts):
        raise LearningError(f"sensor view {spec!r} names a component twice; list each once")
    return View([_COMPONENTS[p]() for p in parts], rule)


#: The view a recording is filtered in when none is asked for, by the task recorded in it: the
#: wall follower keeps one range steady (raw), the midline traverser keeps opposite ranges equal
#: (pairs, the paper's §3.2). A task not listed here, or none recorded, gets ``raw``.
VIEW_FOR_TASK = {"wall-follow-left": "raw", "midline": "pairs"}
DEFAULT_VIEW = "raw"


def view_for_task(task: str | None) -> str:
    """The view for recordings of ``task`` (``DEFAULT_VIEW`` when unknown or None)."""
    return VIEW_FOR_TASK.get(task, DEFAULT_VIEW) if isinstance(task, str) else DEFAULT_VIEW
