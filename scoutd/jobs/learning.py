"""The filter and train jobs: the paper's method from recording files to sidecars and bundles.

Owns: ``FilterRequest`` and ``TrainRequest`` (every option of the characteristic-vector filter
and of training, with its default), reading recordings and CSV files as one training set
(``load_demos``), ``train_from_files`` (the one training job, for ``scoutctl train`` and the
daemon) and their results. Must never: print, compute the method itself (``scoutd.learning``
does) or write a model when anything about the input is wrong.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

from scoutd.jobs.request import JobRequest, RequestError, check_at_least, check_choice
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import (
    SELECTION_METHODS,
    SelectionParams,
    SelectionResult,
    select,
)
from scoutd.outputs import check_output

if TYPE_CHECKING:
    from scoutd.learning.train import TrainResult

SMOOTHING = ("moving_average", "kalman", "none")
#: The training sets: auto = filtered, none = unfiltered, truth = ground-truth filtered (simulation).
TRAIN_SELECTIONS = ("auto", "none", "truth")


@dataclasses.dataclass(frozen=True)
class SelectionRequest(JobRequest):
    """The filter's options; None everywhere means SelectionParams' default (docs/learning.md)."""

    view: str | None = None
    method: str | None = None
    key_threshold: float | None = None
    key_sensors: int | None = None
    smoothing: str | None = None
    smooth_window: int | None = None
    slope_window: int | None = None
    tolerance: float | None = None

    def validate(self) -> None:
        if self.key_threshold is not None and self.key_sensors is not None:
            raise RequestError("--key-threshold", "give either --key-threshold or --key-sensors, not both")
        if self.method is not None:
            check_choice("method", self.method, SELECTION_METHODS)
        if self.smoothing is not None:
            check_choice("smoothing", self.smoothing, SMOOTHING)
        for name, minimum in (("key_sensors", 1), ("smooth_window", 1), ("slope_window", 2)):
            if getattr(self, name) is not None:
                check_at_least(name, getattr(self, name), minimum)
        if self.key_threshold is not None and not self.key_threshold > 0:
            raise RequestError("--key-threshold", f"must be a number above 0, got {self.key_threshold!r}")
        if self.tolerance is not None and self.tolerance < 0:
            raise RequestError("--tolerance", f"must be a number, 0 or more, got {self.tolerance!r}")

    def selection_params(self) -> SelectionParams:
        overrides: dict[str, Any] = {}
        if self.view:
            overrides["view"] = self.view
        if self.key_threshold is not None:
            overrides.update(key_mode="absolute", key_threshold=self.key_threshold)
        if self.key_sensors is not None:
            overrides.update(key_mode="count", key_count=self.key_sensors)
        for name in ("smoothing", "smooth_window", "slope_window", "tolerance", "method"):
            if getattr(self, name) is not None:
                overrides[name] = getattr(self, name)
        return SelectionParams(**overrides)


@dataclasses.dataclass(frozen=True)
class TrainRequest(SelectionRequest):
    """Training a policy bundle from recordings."""

    #: Recordings (.mcap) or CSV files; the daemon's default is every recording in its demos/.
    files: tuple[str, ...] = ()
    #: The bundle to write; the daemon's default is models/model.safetensors in its state directory.
    out: str = ""
    selection: str = "auto"
    seeds: int = 5
    epochs: int = 100
    #: Also train on every recording in this folder (e.g. interventions).
    append: str | None = None
    force: bool = False
    exclude_interrupted: bool = False

    SOCKET_FIELDS: ClassVar[tuple[str, ...]] = ("files", "out", "selection", "seeds", "epochs", "view", "force",
                                                "exclude_interrupted")

    def validate(self) -> None:
        super().validate()
        check_choice("selection", self.selection, TRAIN_SELECTIONS)
        check_at_least("seeds", self.seeds, 1)
        check_at_least("epochs", self.epochs, 1)
        if not self.out:
            raise RequestError("--out", "give the model bundle to write")

    def all_files(self) -> list[str]:
        files = list(self.files)
        if self.append:
            from scoutd.runtime.recording import list_recordings

            files += [str(p) for p in list_recordings(self.append) if str(p) not in files]
        return files


#: Below this many usable steps a 9-6-2 network learns noise; refuse rather than write a model.
MIN_TRAINING_STEPS = 50


def load_demos(paths: list[str], *, exclude_cut_short: bool = False, recover: bool = False) -> DemoArrays:
    """Recordings (.mcap) or CSV files, as one DemoArrays. Raises with the file named.

    ``exclude_cut_short`` leaves out interrupted episodes; ``recover`` writes the complete copy
    of a torn recording beside it (``meta["recovered_files"]``: (original, copy, note) each).
    """
    from scoutd.runtime import recording

    if not paths:
        raise LearningError("give at least one demonstration file")
    parts = []
    for path in paths:
        p = Path(path)
        if not p.exists():
            raise LearningError(f"{p}: no such demonstration file")
        if p.suffix.lower() == ".csv":
            parts.append(_csv_via_import(p))
        else:
            parts.append(recording.load_demo_arrays([p], exclude_cut_short=exclude_cut_short, recover=recover))
    demo = parts[0] if len(parts) == 1 else DemoArrays.concatenate(parts)
    meta = {key: [item for part in parts for item in part.meta.get(key, [])] for key in ("recovered_files", "torn_files")}
    meta["excluded_cut_short_episodes"] = sum(part.meta.get("excluded_cut_short_episodes", 0) for part in parts)
    # the recorded tasks are kept for the default view
    meta["tasks"] = [t for part in parts for t in part.meta.get("tasks", [None])]
    demo = dataclasses.replace(demo, meta={**demo.meta, **meta})
    if demo.steps == 0:
        raise LearningError(f"{', '.join(paths)}: no usable steps (every episode discarded or empty)")
    return demo


def _csv_via_import(path: Path) -> DemoArrays:
    """A CSV goes through the same path as a recording: imported to MCAP in a temp dir, read back."""
    import tempfile

    from scoutd.runtime import recording

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / (path.stem + ".mcap")
        recording.import_csv(path, out)
        demo = recording.load_demo_arrays([out])
    return DemoArrays(demo.sonar_in, demo.cmd, demo.episode, demo.t, demo.label, demo.pose, str(path), demo.meta)


@dataclasses.dataclass(frozen=True)
class TrainOutcome:
    """What ``train_from_files`` produced: the bundle written and what it was trained from."""

    path: Path
    trained: TrainResult
    selection: SelectionResult
    #: (torn original, its complete copy or None, why no copy) for each torn recording used.
    recovered_files: list[tuple[str, str | None, str]]
    excluded_interrupted_episodes: int


def train_from_files(files: list[str], out: str, *, params: SelectionParams, selection: str, seeds: int,
                     epochs: int, progress: bool | None = None, force: bool = False,
                     exclude_interrupted: bool = False) -> TrainOutcome:
    """Everything ``scoutctl train`` does.

    The selection is computed over all the files together, so one characteristic vector
    describes the whole training set (and, with the default view "auto", one view chosen from
    all of them). Nothing is written unless training succeeds, and
    never over an input, a file that is not a model bundle, or (unless ``force``) an existing
    bundle. A torn recording is trained on from its intact part, and its complete copy is
    written beside it (the outcome's ``recovered_files`` says where). Interrupted episodes
    are used unless ``exclude_interrupted``.
    """
    from scoutd.learning.bundle import save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.train import train

    out_path = check_output(out, "model", inputs=files, force=force)
    if not out_path.parent.exists():
        raise LearningError(f"{out_path.parent}: the folder for the model does not exist; create it first")
    demo = load_demos(files, exclude_cut_short=exclude_interrupted, recover=True)
    result = select(demo, params)
    usable = demo.steps if selection == "none" else int(result.keep.sum())
    if usable < MIN_TRAINING_STEPS:
        raise LearningError(
            f"the {selection!r} selection leaves {usable} of {demo.steps} steps, fewer than the "
            f"{MIN_TRAINING_STEPS} a network needs: record more demonstrations or loosen the filter "
            "(--tolerance, --key-sensors)")
    trained = train(demo, result, selection=selection, seeds=list(range(seeds)), epochs=epochs, progress=progress)
    calibration = calibrate_monitor(result, trained.train_mask | trained.val_mask, demo=demo)
    path = save_bundle(out_path, trained, result, calibration)
    return TrainOutcome(path, trained, result, list(demo.meta["recovered_files"]),
                        int(demo.meta["excluded_cut_short_episodes"]))


def run_training(request: TrainRequest, *, progress: bool | None = None, verb: str = "train") -> TrainOutcome:
    """``train_from_files`` as a request asks for it (torch checked first; ``verb`` names the
    job in that message as the user started it)."""
    from scoutd.jobs.common import require_torch

    require_torch(verb)
    return train_from_files(request.all_files(), request.out, params=request.selection_params(),
                            selection=request.selection, seeds=request.seeds, epochs=request.epochs,
                            progress=progress, force=request.force, exclude_interrupted=request.exclude_interrupted)
