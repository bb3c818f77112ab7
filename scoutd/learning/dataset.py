"""Demonstration data as the learning pipeline sees it: plain numpy arrays.

Owns: ``DemoArrays``, the one in-memory shape that recordings (MCAP), CSV imports and
synthetic test data are turned into before filtering and training. Must never: read files,
know about MCAP or CSV, or touch the robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SONAR_COUNT = 16


@dataclass(frozen=True)
class DemoArrays:
    """One or more episodes of demonstration, step-aligned.

    Attributes:
        sonar_in: (T, 16) float64, sonar ranges in inches (255 = no echo).
        cmd: (T, 2) float64, wheel commands sent, (right, left) in 0.1 in/s.
        episode: (T,) int64, episode id of each step; steps of an episode are contiguous.
        t: (T,) float64, seconds since the start of the episode's session (monotonic).
        label: (T,) bool or None; True where the demonstrator was repositioning
            (simulation ground truth; never read by the filter).
        pose: (T, 3) float64 or None; true (x m, y m, heading rad) in simulation, else
            odometry when the source has nothing better.
        source: free-form provenance (file path, CSV name) for error messages.
    """

    sonar_in: np.ndarray
    cmd: np.ndarray
    episode: np.ndarray
    t: np.ndarray
    label: np.ndarray | None = None
    pose: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        steps = self.sonar_in.shape[0]
        if self.sonar_in.ndim != 2:
            raise ValueError(f"{self.source or 'demonstration'}: sonar_in must be 2-D (steps x sonars)")
        for name in ("cmd", "episode", "t", "label", "pose"):
            value = getattr(self, name)
            if value is not None and value.shape[0] != steps:
                raise ValueError(
                    f"{self.source or 'demonstration'}: {name} has {value.shape[0]} rows, sonar_in has {steps}"
                )

    @property
    def steps(self) -> int:
        return int(self.sonar_in.shape[0])

    def episode_slices(self) -> list[tuple[int, slice]]:
        """(episode id, slice) for each contiguous run of one episode id, in order."""
        if self.steps == 0:
            return []
        change = np.flatnonzero(np.diff(self.episode)) + 1
        starts = np.concatenate(([0], change))
        ends = np.concatenate((change, [self.steps]))
        return [(int(self.episode[s]), slice(int(s), int(e))) for s, e in zip(starts, ends, strict=True)]

    def take(self, keep: np.ndarray) -> DemoArrays:
        """The steps where ``keep`` is True, every per-step series with them; ``meta["file_steps"]``
        (the steps of each file loaded, when present) counts the steps kept of each."""
        keep = np.asarray(keep, dtype=bool)
        meta = self.meta
        if "file_steps" in meta:
            bounds = np.cumsum([0, *meta["file_steps"]])
            meta = {**meta, "file_steps": [int(keep[a:b].sum()) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]}
        return DemoArrays(
            sonar_in=self.sonar_in[keep],
            cmd=self.cmd[keep],
            episode=self.episode[keep],
            t=self.t[keep],
            label=None if self.label is None else self.label[keep],
            pose=None if self.pose is None else self.pose[keep],
            source=self.source,
            meta=meta,
        )

    @staticmethod
    def concatenate(parts: list[DemoArrays]) -> DemoArrays:
        """Join demonstrations, renumbering episodes so that ids stay unique."""
        if not parts:
            raise ValueError("no demonstrations given")
        episodes, offset = [], 0
        for part in parts:
            _, inverse = np.unique(part.episode, return_inverse=True)
            episodes.append(inverse.astype(np.int64) + offset)
            offset += int(inverse.max()) + 1 if part.steps else 0

        def cat(name):
            values = [getattr(p, name) for p in parts]
            if any(v is None for v in values):
                return None
            return np.concatenate(values)

        return DemoArrays(
            sonar_in=np.concatenate([p.sonar_in for p in parts]),
            cmd=np.concatenate([p.cmd for p in parts]),
            episode=np.concatenate(episodes),
            t=np.concatenate([p.t for p in parts]),
            label=cat("label"),
            pose=cat("pose"),
            source=", ".join(p.source for p in parts if p.source),
        )
