"""Which appended steps show the network a new situation, and which repeat inputs the base
demonstrations already answer (docs/learning.md §7, seventh pass).

An intervention is recorded where the robot asked for help, but the person drives on past the
new situation, through stretches the base demonstrations cover (on wall-end-round: following
the wall back along its far side after the turn round its end). There the person's command is a
second answer to a question the base answered already (about 1 in/s of wheel difference apart),
and the network, fitting both, forgets the original task. This module measures, for each
appended step, how near its inputs lie to the base's: the mean distance to its ``neighbours``
nearest base steps, every input scaled by the base's own standard deviation. Under ``radius``
the step is at *known inputs*.

Owns: ``KnownInputsRule`` (the measure's knobs and what to do at known inputs), the distance
(pure numpy, vectorised in blocks) and ``KnownInputs``, the per-step result with the base
neighbours' mean command. Must never: read files, train, or decide which steps are base and
which appended (``train`` does, from the caller's ``base_steps``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scoutd.learning.errors import LearningError

#: What an appended step at known inputs becomes: "drop" leaves it out of training; "base-command"
#: keeps it with the mean command of its base neighbours in place of the person's (the sample
#: count stays, the conflicting answer goes).
AT_KNOWN_INPUTS = ("drop", "base-command")
#: Rows of the query compared at once: a block of 512 against a few thousand base steps is a few
#: megabytes, where the whole matrix of two 5000-step sets would be 200 MB.
_BLOCK_ROWS = 512
#: An input the base holds constant (a sonar that never echoed) keeps scale 1, as in training.
_MIN_SCALE = 1e-6


@dataclass(frozen=True)
class KnownInputsRule:
    """When an appended step counts as at known inputs, and what becomes of it."""

    #: Mean distance, in the base's standard deviations, to the nearest base steps under which a
    #: step's inputs are the base's. 2.0: at the third pass's 1.0 (a quarter of wall-end-round's
    #: usable intervention steps), the base's command in their place met the original-task goal on
    #: round 1's interventions (0.83 x) but not on the larger set a later round had forgotten on
    #: (1.31 x); at 2.0 (37 %) both (0.98 x and 1.01 x). docs/learning.md §7, seventh pass.
    radius: float = 2.0
    #: How many nearest base steps the mean is over: one neighbour would call a step known beside a
    #: single stray base step (a repositioning the filter kept); ten is about one second of driving.
    neighbours: int = 10
    at_known: str = "drop"

    def __post_init__(self) -> None:
        if not (isinstance(self.radius, int | float) and np.isfinite(self.radius) and self.radius > 0):
            raise LearningError(f"the known-inputs radius must be a number above 0, got {self.radius!r}")
        if not (isinstance(self.neighbours, int) and self.neighbours >= 1):
            raise LearningError(
                f"the known-inputs neighbours must be a whole number of at least 1, got {self.neighbours!r}"
            )
        if self.at_known not in AT_KNOWN_INPUTS:
            raise LearningError(f"at known inputs: use one of {', '.join(AT_KNOWN_INPUTS)}, got {self.at_known!r}")


@dataclass(frozen=True)
class KnownInputs:
    """Per query step: its mean scaled distance to the nearest base steps, whether that is under
    the radius, and the mean command of those base steps."""

    mean_distance: np.ndarray
    known: np.ndarray
    base_command: np.ndarray
    rule: KnownInputsRule

    @property
    def known_steps(self) -> int:
        return int(self.known.sum())

    def summary(self) -> dict:
        return {
            "radius": float(self.rule.radius),
            "neighbours": int(self.rule.neighbours),
            "at_known": self.rule.at_known,
            "appended_steps": int(self.known.size),
            "known_steps": self.known_steps,
        }


def base_scale(base_inputs: np.ndarray) -> np.ndarray:
    """Each input's standard deviation over the base steps (1 where the base holds it constant)."""
    std = np.asarray(base_inputs, dtype=np.float64).std(axis=0)
    return np.where(std < _MIN_SCALE, 1.0, std)


def nearest_base_steps(
    base_inputs: np.ndarray, query_inputs: np.ndarray, neighbours: int, scale: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """For each query row: the indices of its ``neighbours`` nearest base rows and their
    Euclidean distances, every column divided by ``scale`` (fewer neighbours when the base has
    fewer rows)."""
    base = np.asarray(base_inputs, dtype=np.float64) / scale
    query = np.asarray(query_inputs, dtype=np.float64) / scale
    k = min(int(neighbours), base.shape[0])
    index = np.empty((query.shape[0], k), dtype=np.int64)
    distance = np.empty((query.shape[0], k), dtype=np.float64)
    base_sq = (base**2).sum(axis=1)
    for first in range(0, query.shape[0], _BLOCK_ROWS):
        block = query[first : first + _BLOCK_ROWS]
        # |q - b|^2 = |q|^2 + |b|^2 - 2 q.b, clipped at 0 against rounding
        sq = np.maximum((block**2).sum(axis=1)[:, None] + base_sq[None, :] - 2.0 * block @ base.T, 0.0)
        part = np.argpartition(sq, k - 1, axis=1)[:, :k]
        index[first : first + len(block)] = part
        distance[first : first + len(block)] = np.sqrt(np.take_along_axis(sq, part, axis=1))
    return index, distance


def known_inputs(
    base_inputs: np.ndarray, base_command: np.ndarray, query_inputs: np.ndarray, rule: KnownInputsRule
) -> KnownInputs:
    """Which of ``query_inputs`` lie among ``base_inputs`` (see the module docstring).

    Raises:
        LearningError: no base steps to compare with, or inputs of different widths.
    """
    base_inputs = np.asarray(base_inputs, dtype=np.float64)
    query_inputs = np.asarray(query_inputs, dtype=np.float64)
    if base_inputs.ndim != 2 or query_inputs.ndim != 2 or base_inputs.shape[1] != query_inputs.shape[1]:
        raise LearningError(
            f"known inputs: base and appended inputs must be (steps x inputs) of one width, "
            f"got {base_inputs.shape} and {query_inputs.shape}"
        )
    if base_inputs.shape[0] == 0:
        raise LearningError("known inputs: no base step to compare the appended steps with")
    index, distance = nearest_base_steps(base_inputs, query_inputs, rule.neighbours, base_scale(base_inputs))
    mean_distance = distance.mean(axis=1) if distance.size else np.zeros(query_inputs.shape[0])
    command = np.asarray(base_command, dtype=np.float64)[index].mean(axis=1) if index.size else np.zeros((0, 2))
    return KnownInputs(mean_distance, mean_distance < rule.radius, command, rule)
