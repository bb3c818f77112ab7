"""The sensor view chosen from the recordings themselves (``--view auto``).

Owns: scoring each candidate view (``raw``, ``pairs``, ``rates``) by how well its key sensor
describes a demonstrated behaviour, picking the best and the form it is filtered in
(``FILTER_FORM``: ``nearest`` for raw, ``opposite`` for pairs), naming the runner-up and the margin,
warning when the margin is small, and estimating from how the margin grew between half and
all of the data how much more demonstration would settle it, and recording how an unsettled
choice was settled (``settled``). Must never: read files, look at the demonstrator's labels, or
filter (``selection.select`` does, with the view chosen here, and settles a small margin by
filtering in the two leading candidates).

The score of a view is the product of two dimensionless ratios, lower is better:

* consistency: the key sensor's standard deviation over the median deviation of the view's
  informative sensors (the paper's idea of a key sensor, relative to that view's spread);
* concentration: the median over the 90th percentile of the key sensor's distance to its
  characteristic reading, i.e. how much of the time it sits at that reading compared with
  its excursions. A rate view's key sensor (a derivative of readings that refresh once a
  second) or a sensor that drifts scores near 1 here, however small its deviation.

Either ratio alone picked a wrong view on some simulator recordings (docs/learning.md).

A candidate's key sensor is the most consistent of its view's sensors that can be filtered in
the view's arc form (no non-opposite pair) and is measured, not a no-echo sentinel, on most
steps (``KEY_MEASURED_FRACTION``); the spread it is compared with is every informative sensor's.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import numpy as np

from scoutd.learning.characteristic import KeySensorRule, fullest_bin_mean
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.views import InformativeRule, make_view

#: Candidate views; compositions are not scored (their best sensor is one of these views').
AUTO_VIEWS = ("raw", "pairs", "rates")
#: The form a chosen view is filtered in: the same idea with every sonar measured as the nearest
#: echo over its arc (``views.NEAREST_HALF_WIDTH``), whose range does not grow while the robot
#: merely turns, as one beam's does. On seeds 1-6 of both tasks and both persons it lifted the
#: worst of precision and recall from 0.80 to 0.84 (docs/learning.md). Rates have no such form.
FILTER_FORM = {"raw": "nearest", "pairs": "opposite"}


def filter_form(scored: ViewScore) -> tuple[str, str]:
    """(view, key sensor) a scored candidate is filtered in.

    The key sensor is chosen on the single beams, where the paper's consistency rule is settled
    (sonar_4, sonar_4-sonar_12 on 12/12 sessions), and measured over its arc: in the arc form
    itself a diagonal pair sometimes won and filtered worse (docs/learning.md). A candidate
    without an arc form (rates), or a key sensor given without one, is filtered as it was scored;
    ``score_view`` never picks such a key in a view that has an arc form.
    """
    form = FILTER_FORM.get(scored.view)
    key = arc_counterpart(scored.key_sensor, form) if form else None
    if form and key:
        return form, key
    return scored.view, scored.key_sensor


def arc_counterpart(sensor: str, form: str) -> str | None:
    """The sensor of view ``form`` that measures single-beam ``sensor`` over its arc, if any.

    ``sonar_4`` -> ``nearest_4``; ``sonar_4-sonar_12`` -> ``nearest_4-nearest_12`` (opposite pairs
    only; other pairs have no arc form, as overlapping arcs often share an echo).
    """
    name = "-".join(part.replace("sonar_", "nearest_", 1) for part in sensor.split("-"))
    return name if name in make_view(form).sensor_names else None


def _has_filter_form(view: str, sensor_names: tuple[str, ...]) -> np.ndarray:
    """Per sensor of single-beam ``view``: can it be filtered in the view's arc form
    (``FILTER_FORM``)? All True for a view without one (rates).

    Only these may be a candidate's key sensor: a pair of sonars that are not opposite has no arc
    form, and differences two beams that see different walls (``sonar_4-sonar_14``) or overlap
    (``sonar_4-sonar_6``). It could win the score by holding its reading while the person held
    the wall, and then filtered at precision 0.40-0.58 where the arc form of the same recording
    filtered at 0.87-0.98 (six sets of the demonstrator sweep; docs/learning.md).
    """
    form = FILTER_FORM.get(view)
    return np.array([form is None or arc_counterpart(name, form) is not None for name in sensor_names], dtype=bool)


#: A candidate's key sensor must be measured (not made of a no-echo sentinel) on more than this
#: share of the steps: a pair with one side that mostly sees nothing (``sonar_2-sonar_10`` along
#: one wall, 89 % sentinel) is that one beam minus the sentinel, held by the absence of an echo.
#: It won the score and the settle on the sweep's share-40 wall rows (0.59 / 0.39 against
#: 0.97 / 0.89 for ``nearest_4``). Keys picked on seeds 1-12 sit at 0-10 % sentinel.
KEY_MEASURED_FRACTION = 0.5

#: Below this relative margin (runner-up score / best - 1) the choice is reported as unsettled.
SMALL_MARGIN = 0.5
#: Below this relative margin between the two most consistent sensors the key sensor is unsettled.
SMALL_KEY_MARGIN = 0.10


@dataclass(frozen=True)
class ViewScore:
    view: str
    score: float
    consistency: float
    concentration: float
    key_sensor: str
    key_runner_up: str
    key_margin: float  # runner-up deviation / key deviation - 1


@dataclass(frozen=True)
class ViewChoice:
    """The chosen view with its reasons; ``to_dict`` is what the sidecar stores.

    ``scored_view`` is the candidate that won (raw, pairs or rates); ``view`` is the form it is
    filtered in (``FILTER_FORM``); the runner-up and the margin are between candidates.
    """

    view: str
    runner_up: str
    margin: float
    scores: tuple[ViewScore, ...]
    half_data_margin: float
    warning: str
    reason: str
    scored_view: str
    key_sensor: str  # the chosen view's key sensor (the scored key, measured over its arc)
    #: When the margin was small: the drop separation (``selection.drop_separation``) of the
    #: best-scored candidate and of the runner-up, each filtered in its form (None: it dropped
    #: nothing, or could not be filtered); empty otherwise.
    separations: tuple[float | None, ...] = ()

    def to_dict(self) -> dict:
        return {
            "view": self.view,
            "scored_view": self.scored_view,
            "key_sensor": self.key_sensor,
            "runner_up": self.runner_up,
            "margin": self.margin,
            "half_data_margin": self.half_data_margin,
            "warning": self.warning,
            "reason": self.reason,
            "scores": [asdict(s) for s in self.scores],
            "separations": list(self.separations),
        }


def score_view(demo: DemoArrays, view: str, key_rule: KeySensorRule, informative: InformativeRule) -> ViewScore:
    """How well ``view``'s most consistent sensor describes the demonstration (lower is better)."""
    shape = make_view(view, informative)
    readings = shape(demo)
    deviations = readings.values.std(axis=0)
    spread = deviations[~readings.uninformative]
    measured = shape.sentinel_shares(demo.sonar_in) < 1.0 - KEY_MEASURED_FRACTION
    eligible = ~readings.uninformative & _has_filter_form(view, readings.sensor_names) & measured
    if not eligible.any():
        raise LearningError(
            f"view {view!r} has no informative sensor measured on most steps that can be filtered "
            f"in its arc form {FILTER_FORM.get(view)!r}"
        )
    order = [int(i) for i in np.argsort(deviations, kind="stable") if eligible[i]]
    key = order[0]
    characteristic = fullest_bin_mean(readings.values[:, key], key_rule.bins)[0]
    consistency = float(deviations[key] / max(np.median(spread), 1e-12))
    distance = np.abs(readings.values[:, key] - characteristic)
    concentration = float(np.median(distance) / max(np.quantile(distance, 0.9), 1e-12))
    if np.quantile(distance, 0.9) <= 1e-12:
        concentration = 1.0  # never leaves its reading: says nothing about the behaviour
    others = order[1:]
    runner = others[0] if others else key
    key_margin = float(deviations[runner] / max(deviations[key], 1e-12) - 1.0) if others else math.inf
    return ViewScore(
        view,
        consistency * concentration,
        consistency,
        concentration,
        readings.sensor_names[key],
        readings.sensor_names[runner],
        key_margin,
    )


def _first_half(demo: DemoArrays) -> DemoArrays:
    """The first half of every episode: the same person, half the demonstration."""
    keep = np.zeros(demo.steps, dtype=bool)
    for _, part in demo.episode_slices():
        keep[part.start : part.start + (part.stop - part.start) // 2] = True
    return demo.take(keep)


def _ranked(demo: DemoArrays, key_rule: KeySensorRule, informative: InformativeRule) -> list[ViewScore]:
    scores = []
    for view in AUTO_VIEWS:
        try:
            scores.append(score_view(demo, view, key_rule, informative))
        except LearningError:
            continue  # e.g. every sensor of the view uninformative: it cannot be chosen
    return sorted(scores, key=lambda s: s.score)


def _margin(ranked: list[ViewScore]) -> float:
    return ranked[1].score / max(ranked[0].score, 1e-12) - 1.0 if len(ranked) > 1 else math.inf


def choose_view(
    demo: DemoArrays, key_rule: KeySensorRule | None = None, informative: InformativeRule | None = None
) -> ViewChoice:
    """Pick the view of the demonstration whose key sensor best describes the behaviour.

    Raises:
        LearningError: no candidate view has an informative sensor.
    """
    key_rule = key_rule or KeySensorRule()
    informative = informative or InformativeRule()
    ranked = _ranked(demo, key_rule, informative)
    if not ranked:
        raise LearningError(
            f"{demo.source or 'demonstration'}: no view has an informative sensor: check that "
            "the sonars were switched on"
        )
    best, margin = ranked[0], _margin(ranked)
    runner = ranked[1].view if len(ranked) > 1 else ""
    half = _ranked(_first_half(demo), key_rule, informative) if demo.steps >= 4 else []
    half_margin = _margin(half) if half and half[0].view == best.view else -_margin(half) if half else math.nan
    view, key_sensor = filter_form(best)
    form = f" ({best.view}, each sonar measured as the nearest echo over its arc)" if view != best.view else ""
    measured = f" (measured as {key_sensor})" if key_sensor != best.key_sensor else ""
    reason = (
        f"view {view}{form}: key sensor {best.key_sensor}{measured} holds its reading most consistently "
        f"(score {best.score:.3g} = consistency {best.consistency:.2f} x concentration "
        f"{best.concentration:.2f}); runner-up {runner or 'none'}"
        + (f" scores {ranked[1].score:.3g}, margin {margin:.0%}" if runner else "")
    )
    warnings = []
    if margin < SMALL_MARGIN:
        warnings.append(
            f"the view is unsettled (runner-up {runner} within {margin:.0%}); "
            + _more_data(demo, margin, half_margin, SMALL_MARGIN)
            + f", or give --view {view}"
        )
    if best.key_margin < SMALL_KEY_MARGIN:
        warnings.append(
            f"the key sensor is unsettled ({best.key_runner_up} within {best.key_margin:.0%} of "
            f"{best.key_sensor}): record longer sessions or give --key-sensors"
        )
    return ViewChoice(
        view, runner, margin, tuple(ranked), half_margin, "; ".join(warnings), reason, best.view, key_sensor
    )


def settled(choice: ViewChoice, separations: tuple[float, float], winner: int) -> ViewChoice:
    """``choice`` after an unsettled margin was settled by filtering in its two leading
    candidates (``selection.select`` does): ``separations`` are their drop separations, in score
    order, and ``winner`` (0 or 1) the one kept. Both are named in the reason; the warning stays.

    On seeds 1-6 of both tasks and both persons and on the synthetic sessions, every session
    whose margin was under ``SMALL_MARGIN`` was settled to the candidate that filters best
    (docs/learning.md): a single beam in a hallway scores close to the pair, but its drops sit
    no further out than its kept steps (separation -0.06..0.17 against 0.16..0.23).
    """
    first, second = choice.scores[0], choice.scores[1]
    won, lost = (first, second) if winner == 0 else (second, first)
    view, key_sensor = filter_form(won)
    lost_view = filter_form(lost)[0]
    reason = (
        f"{choice.reason}; settled by filtering in both: the drops stand out "
        f"{separations[winner]:.2f} of the distance's range in {view} against "
        f"{separations[1 - winner]:.2f} in {lost_view}"
        + (f", so view {view} with key sensor {key_sensor} is used" if winner else "")
    )
    return replace(
        choice,
        view=view,
        runner_up=lost.view,
        scored_view=won.view,
        key_sensor=key_sensor,
        reason=reason,
        warning=choice.warning.replace(f"--view {choice.view}", f"--view {view}"),
        separations=tuple(float(x) if math.isfinite(x) else None for x in separations),
    )


def _more_data(demo: DemoArrays, margin: float, half_margin: float, wanted: float) -> str:
    """How much more demonstration would lift the margin to ``wanted``, from its growth so far."""
    duration_s = sum(float(demo.t[p.stop - 1] - demo.t[p.start]) for _, p in demo.episode_slices())
    if not math.isfinite(half_margin) or half_margin <= -1.0 or margin <= half_margin:
        return (
            f"it did not grow from half to all of the {duration_s:.0f} s recorded, so more of the same "
            "demonstration may not settle it"
        )
    growth = math.log1p(margin) - math.log1p(half_margin)  # per doubling of the data
    doublings = (math.log1p(wanted) - math.log1p(margin)) / growth
    more_s = duration_s * (2.0**doublings - 1.0)
    return f"about {more_s:.0f} s more demonstration would settle it (the margin grew {growth:.2f} log per doubling)"
