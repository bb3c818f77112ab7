"""The filter and train jobs: the paper's method from recording files to sidecars and bundles.

Owns: ``FilterRequest`` and ``TrainRequest`` (every option of the characteristic-vector filter
and of training, with its default), reading recordings and CSV files as one training set
(``load_demos``; ``distinct_recordings``: each recording once), ``run_filter`` (sidecars and
figures per recording), ``train_from_files`` (the one training job, for ``scoutctl train`` and
the daemon) and their typed results (``FilterResult``, ``TrainOutcome``). Must never: print,
compute the method itself (``scoutd.learning`` does), write a model when anything about the
input is wrong, or write a sidecar or figure before every file given was read and every output
and folder checked.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from firmware_proto.units import S16_MAX, SONAR_MAX_IN
from scoutd.jobs.common import writable_folder
from scoutd.jobs.events import Listeners
from scoutd.jobs.request import JobRequest, RequestError, check_at_least, check_choice
from scoutd.learning.dataset import DemoArrays
from scoutd.learning.errors import LearningError
from scoutd.learning.known_inputs import AT_KNOWN_INPUTS, KnownInputsRule
from scoutd.learning.selection import (
    SELECTION_METHODS,
    SelectionParams,
    SelectionResult,
    load_sidecar,
    median_step_s,
    min_episode_steps,
    save_sidecar,
    select,
    sidecar_path,
)
from scoutd.learning.views import make_view
from scoutd.outputs import check_output, check_output_parent, same_file

if TYPE_CHECKING:
    from scoutd.learning.train import TrainResult

SMOOTHING = ("moving_average", "kalman", "none")
#: The training sets: auto = filtered, none = unfiltered, truth = ground-truth filtered (simulation).
TRAIN_SELECTIONS = ("auto", "none", "truth")
#: With --append, the recordings the view and key sensors are chosen from (TrainRequest.choose_from).
CHOOSE_FROM = ("files", "all")


@dataclasses.dataclass(frozen=True)
class SelectionRequest(JobRequest):
    """The filter's options; None everywhere means SelectionParams' default (docs/learning.md)."""

    view: str | None = None
    method: str | None = None
    key_threshold: float | None = None
    key_sensors: int | None = None
    #: Exactly these sensors of the view as key sensors (``--key-sensor``, key mode "named"): a
    #: retraining with ``--append`` keeps the ones the base demonstrations chose, so the
    #: characteristic vector keeps describing the taught task. Needs a view other than auto.
    key_sensor_names: tuple[str, ...] = ()
    smoothing: str | None = None
    smooth_window: int | None = None
    slope_window: int | None = None
    tolerance: float | None = None

    def validate(self) -> None:
        if self.key_threshold is not None and self.key_sensors is not None:
            raise RequestError("--key-threshold", "give either --key-threshold or --key-sensors, not both")
        if self.key_sensor_names:
            if self.key_threshold is not None or self.key_sensors is not None:
                raise RequestError(
                    "--key-sensor", "names the key sensors itself: give it without --key-threshold or --key-sensors"
                )
            if self.view in (None, "auto"):
                raise RequestError(
                    "--key-sensor",
                    "names sensors of one view: give that view too (--view nearest --key-sensor nearest_4)",
                )
        if self.view is not None and self.view != "auto":
            try:
                make_view(self.view)  # the one that names the views, before any file is read
            except LearningError as exc:
                raise RequestError("--view", f"{exc}, or auto (the default: chosen from the recordings)") from None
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
        if self.key_sensor_names:
            overrides.update(key_mode="named", key_sensor_names=tuple(self.key_sensor_names))
        for name in ("smoothing", "smooth_window", "slope_window", "tolerance", "method"):
            if getattr(self, name) is not None:
                overrides[name] = getattr(self, name)
        return SelectionParams(**overrides)


@dataclasses.dataclass(frozen=True)
class FilterRequest(SelectionRequest):
    """The characteristic-vector filter on recordings: a sidecar beside each (and figures)."""

    #: Recordings (.mcap) or CSV files; each is filtered on its own (its own view and vector).
    files: tuple[str, ...] = ()
    #: Folder for the paper's Figure 2 and Figure 3 of each file as PNGs; None: no figures.
    plot: str | None = None

    def validate(self) -> None:
        super().validate()
        if not self.files:
            raise RequestError("FILE", "give at least one recording (.mcap) or CSV file to filter")


@dataclasses.dataclass(frozen=True)
class FilterResult:
    """What the filter found in one recording and wrote beside it."""

    file: str
    sidecar: Path
    #: What the sidecar it replaced said, in a few words ("unreadable"); None: there was none.
    replaced: str | None
    view: str
    #: How the view was chosen (reason, runner-up, warning) when it was not given; else None.
    view_choice: Mapping[str, Any] | None
    key_sensors: tuple[str, ...]
    characteristic_vector: tuple[float, ...]
    tolerance: float
    kept_fraction: float
    steps: int
    #: Per episode: its id, steps and kept fraction.
    episodes: tuple[Mapping[str, Any], ...]
    #: Precision and recall against the demonstrator's ground truth (simulation), else None.
    scores: Mapping[str, Any] | None
    #: The figures written (empty without ``plot``).
    plots: tuple[str, ...]
    #: Per episode id: 1 for a kept step, 0 for a dropped one.
    masks: Mapping[str, tuple[int, ...]]
    #: The whole selection, intermediates included (its JSON form is the ``selection`` key).
    selection: SelectionResult = dataclasses.field(repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        out = {
            "file": self.file,
            "sidecar": str(self.sidecar),
            "view": self.view,
            "replaced": self.replaced,
            "key_sensors": list(self.key_sensors),
            "characteristic_vector": list(self.characteristic_vector),
            "tolerance": self.tolerance,
            "kept_fraction": self.kept_fraction,
            "steps": self.steps,
            "episodes": [dict(e) for e in self.episodes],
            "scores": self.scores,
            "view_choice": self.view_choice,
        }
        if self.plots:
            out["plots"] = list(self.plots)
        out["masks"] = {eid: list(mask) for eid, mask in self.masks.items()}
        out["selection"] = self.selection.to_json_dict()
        return out


def _previous_sidecar(path: Path) -> str | None:
    """What an existing sidecar at ``path`` said, in a few words; None when there is none."""
    if not path.exists():
        return None
    try:
        old = load_sidecar(path)
    except LearningError:
        return "unreadable"
    return f"view {old.view}, key sensors {', '.join(old.key_names)}, kept {old.kept_fraction:.1%}"


def _filter_outputs(path: str, plot_dir: str | None) -> tuple[Path, list[Path]]:
    """The sidecar and figures the filter writes for ``path``, checked before any work: ours
    are regenerated, a file of any other kind in their place is never replaced."""
    sidecar = check_output(sidecar_path(path), "sidecar", inputs=[path])
    figures = []
    if plot_dir:
        stem = Path(path).stem
        figures = [
            check_output(Path(plot_dir) / f"{stem}-{name}.png", "figure", inputs=[path])
            for name in ("deviation", "selection")
        ]
    return sidecar, figures


def _figure(png: Path, draw, *args) -> str:
    """``draw(*args, png)``; a figure that cannot be written is one LearningError naming it."""
    try:
        return str(draw(*args, png))
    except OSError as exc:
        raise LearningError(
            f"{png}: cannot write the figure: {exc.strerror or exc}; no sidecar was changed, free some "
            "space or give --plot another folder"
        ) from None


def run_filter(request: FilterRequest, *, listeners: Listeners | None = None) -> tuple[FilterResult, ...]:
    """Filter each file on its own and write its sidecar (and figures); a ``filtered`` event per
    file as its sidecar is written (``detail["result"]`` is its FilterResult).

    Every file is read and filtered, every output checked and every folder written to tried
    (the figure folder made) before the first figure or sidecar is written; the figures go
    before the sidecars, so that a failure at any point leaves every sidecar as it was.

    Raises:
        LearningError, RecordingError: a file that cannot be filtered, named.
        OutputRefusedError: a sidecar or figure path holds a file that is not ours, or a folder
            they go to cannot be made or written.
    """
    listeners = listeners or Listeners()
    params = request.selection_params()
    outputs = {path: _filter_outputs(path, request.plot) for path in request.files}
    filtered = []
    for path in request.files:
        demo = load_demos([path])
        filtered.append((path, demo, select(demo, params)))
    for folder in dict.fromkeys(outputs[path][0].parent for path in request.files):
        writable_folder(folder, "the selection sidecars beside the recordings", make=False)
    if request.plot:  # last: a figure folder it made goes again when it cannot be written
        writable_folder(request.plot, "the figures (--plot)")
    plots: dict[str, tuple[str, ...]] = {}
    for path, demo, selection in filtered:
        plots[path] = ()
        if request.plot:
            from scoutd.reports.filter_plots import plot_deviations, plot_selection_trajectory

            deviation_png, selection_png = outputs[path][1]
            plots[path] = (
                _figure(deviation_png, plot_deviations, selection),
                _figure(selection_png, plot_selection_trajectory, demo, selection),
            )
    results = []
    for path, demo, selection in filtered:
        previous = _previous_sidecar(sidecar_path(path))
        sidecar = save_sidecar(selection, path)
        slices = demo.episode_slices()
        result = FilterResult(
            file=str(path),
            sidecar=sidecar,
            replaced=previous,
            view=selection.view,
            view_choice=selection.extra.get("view_choice"),
            key_sensors=tuple(selection.key_names),
            characteristic_vector=tuple(float(v) for v in selection.characteristic_vector),
            tolerance=selection.tolerance,
            kept_fraction=selection.kept_fraction,
            steps=demo.steps,
            episodes=tuple(
                {
                    "episode": eid,
                    "steps": int(part.stop - part.start),
                    "kept_fraction": float(selection.keep[part].mean()),
                }
                for eid, part in slices
            ),
            scores=selection.scores,
            plots=plots[path],
            masks={str(eid): tuple(int(k) for k in selection.keep[part]) for eid, part in slices},
            selection=selection,
        )
        results.append(result)
        listeners.emit(
            "filtered",
            f"{path}: kept {result.kept_fraction:.1%} of {result.steps} steps, sidecar {sidecar}",
            file=str(path),
            result=result,
        )
    return tuple(results)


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
    #: With ``append``: hold out validation episodes from the files given and from the appended
    #: ones each on their own, so the seed kept is judged on both (the improve loop: otherwise
    #: the last episodes, all interventions, alone choose it, blind to the original task).
    validate_apart: bool = False
    #: With ``append``: the appended recordings newest first (by name: their session time), so
    #: the validation hold-out (the last episodes) takes the oldest of them and the newest always
    #: train. The improve loop: each round's new interventions are the very situations it just
    #: asked for help in; held out, they never teach (docs/learning.md §7, fourth pass).
    append_newest_first: bool = False
    #: With ``append``: the files given weigh at least this share of the training (and
    #: validation) loss as a group, however many steps the appended recordings add (0 < share < 1;
    #: 0.5: as much as all the appended ones together); None: every step weighs the same. The
    #: improve loop: 4500 intervention steps outnumbered 1800 base ones 2.5 to 1 and the original
    #: task was forgotten (docs/learning.md §7, fifth pass).
    base_share: float | None = None
    #: With ``append``: what becomes of an appended step whose inputs lie among the files given's
    #: usable steps ("drop" or "base-command", ``scoutd.learning.known_inputs``); None: it trains as
    #: recorded. The improve loop: intervention steps at inputs the straight wall shows answer
    #: them otherwise than the base, and the original task is forgotten (docs/learning.md §7).
    known_inputs: str | None = None
    #: The mean scaled distance to the nearest base steps under which inputs are known; None: the
    #: rule's default (``KnownInputsRule.radius``).
    known_radius: float | None = None
    #: With ``append``: where the view and key sensors are chosen when the request does not name
    #: them: "files" (default), from the files given alone, the taught task, then applied to the
    #: appended recordings too; "all", from everything together. Why: wall-end-round's
    #: interventions made the right-hand sensor the most consistent of all, and a network retrained
    #: on that key forgot the original task (docs/learning.md §7, ninth pass).
    choose_from: str = "files"
    #: The share of episodes held out to validate on (``train``'s ``val_fraction``); 0: none, when
    #: something else chooses the seed kept (the improve loop's seed check). Not on the command line.
    validation_fraction: float = 0.2
    #: A model bundle every seed's network starts from (its weights, re-expressed for this set's
    #: input scaling) instead of afresh; None: afresh. The improve loop's ``--warm-start``. Not on
    #: the command line.
    start_from: str | None = None
    force: bool = False
    exclude_interrupted: bool = False

    SOCKET_FIELDS: ClassVar[tuple[str, ...]] = (
        "files",
        "out",
        "selection",
        "seeds",
        "epochs",
        "view",
        # the filter's options and --append, as the verb takes them (a daemon that dropped them
        # would train on other settings than the user asked for, and say nothing)
        "method",
        "key_threshold",
        "key_sensors",
        "key_sensor_names",
        "smoothing",
        "smooth_window",
        "slope_window",
        "tolerance",
        "append",
        "base_share",
        "choose_from",
        "force",
        "exclude_interrupted",
    )

    def validate(self) -> None:
        super().validate()
        check_choice("selection", self.selection, TRAIN_SELECTIONS)
        check_at_least("seeds", self.seeds, 1)
        check_at_least("epochs", self.epochs, 1)
        if not self.out:
            raise RequestError("--out", "give the model bundle to write")
        if self.validate_apart and not self.append:
            raise RequestError("--append", "validating the appended recordings apart needs them: give --append DIR")
        if self.append_newest_first and not self.append:
            raise RequestError("--append", "ordering the appended recordings needs them: give --append DIR")
        if self.base_share is not None:
            if not (isinstance(self.base_share, int | float) and 0.0 < self.base_share < 1.0):
                raise RequestError(
                    "--base-share",
                    f"must be a number between 0 and 1 (0.5: base as much as appended), got {self.base_share!r}",
                )
            if not self.append:
                raise RequestError(
                    "--base-share", "weighs the files given against appended recordings: give --append DIR"
                )
        if self.known_inputs is not None:
            check_choice("known_inputs", self.known_inputs, AT_KNOWN_INPUTS)
            if not self.append:
                raise RequestError(
                    "--known-inputs", "judges appended recordings against the files given: give --append DIR"
                )
        if self.known_radius is not None:
            check_known_radius(self.known_radius)
        check_choice("choose_from", self.choose_from, CHOOSE_FROM)
        if self.choose_from != "files" and not self.append:
            raise RequestError(
                "--choose-from", "chooses between the files given and appended recordings: give --append DIR"
            )
        if not 0.0 <= self.validation_fraction < 1.0:
            raise RequestError(
                "validation_fraction", f"must be a share from 0 up to below 1, got {self.validation_fraction!r}"
            )

    def known_inputs_rule(self) -> KnownInputsRule | None:
        if self.known_inputs is None:
            return None
        radius = KnownInputsRule.radius if self.known_radius is None else float(self.known_radius)
        return KnownInputsRule(radius=radius, at_known=self.known_inputs)

    def all_files(self) -> list[str]:
        """The files given, then every recording in ``append`` that holds an episode (a run
        that never handed over leaves an intervention file of events only: nothing to learn
        from, and no reason to refuse the folder), in name order or, with
        ``append_newest_first``, the reverse."""
        files = list(self.files)
        if self.append:
            from scoutd.runtime.recording import list_recordings

            appended = [str(p) for p in list_recordings(self.append) if str(p) not in files and _holds_an_episode(p)]
            files += sorted(appended, reverse=True) if self.append_newest_first else appended
        return files


def check_known_radius(radius: Any) -> None:
    """RequestError unless ``radius`` is a number above 0 (the known-inputs radius)."""
    import math

    if isinstance(radius, bool) or not isinstance(radius, int | float) or not math.isfinite(radius) or radius <= 0:
        raise RequestError(
            "--known-radius",
            f"must be a number above 0 (in the base's standard deviations; {KnownInputsRule.radius:g} by default), "
            f"got {radius!r}",
        )


def _holds_an_episode(path: Path) -> bool:
    """False only for a readable recording without one episode; any other trouble is left for
    loading to report, with the file named."""
    from scoutd.runtime.recording import RecordingError, open_recording

    try:
        return bool(open_recording(path).episodes)
    except RecordingError:
        return True


def _content_hash(path: Path) -> str | None:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as stream:
            while block := stream.read(1 << 20):
                digest.update(block)
    except OSError:
        return None  # loading names the file and the trouble
    return digest.hexdigest()


def distinct_recordings(files: list[str]) -> tuple[list[int], tuple[str, ...]]:
    """The indices of ``files`` that are each a recording of their own, and a line for each
    one left out: the same file (or the same content) given again, or a torn recording given
    with its recovered copy (one recording: the copy repeats the torn file's readable part).
    Of each such group the first given is kept, so a file given stays before an appended one."""
    from scoutd.runtime.recording import recovered_copy_of, recovered_path_for

    kept: list[int] = []
    hashes: dict[int, str | None] = {}
    notes = []
    for index, name in enumerate(files):
        path = Path(name)
        hashes[index] = _content_hash(path)
        note = None
        for earlier in kept:
            other = Path(files[earlier])
            if same_file(path, other):
                note = f"{name}: the same file as {files[earlier]}, given twice"
            elif hashes[index] is not None and hashes[index] == hashes[earlier]:
                note = f"{name}: the same content as {files[earlier]}"
            elif same_file(recovered_path_for(other), path) and recovered_copy_of(path, other):
                note = f"{name}: the recovered copy of {files[earlier]}, one recording with it"
            elif same_file(recovered_path_for(path), other) and recovered_copy_of(other, path):
                note = f"{name}: the torn original of {files[earlier]}, its recovered copy: one recording"
            if note:
                notes.append(f"{note}; trained on once, from {files[earlier]}")
                break
        if note is None:
            kept.append(index)
    return kept, tuple(notes)


#: What the train report calls the robot of a recording made before recordings named theirs.
UNKNOWN_ROBOT = "unknown"


def steps_by_robot(demo: DemoArrays, train_mask) -> dict[str, dict[str, int]]:
    """Per robot: the steps its files gave and how many of them trained (``train_mask``)."""
    counts: dict[str, dict[str, int]] = {}
    start = 0
    for robot, steps in zip(demo.meta["robots"], demo.meta["file_steps"], strict=True):
        row = counts.setdefault(robot or UNKNOWN_ROBOT, {"steps": 0, "train_steps": 0})
        row["steps"] += steps
        row["train_steps"] += int(train_mask[start : start + steps].sum())
        start += steps
    return counts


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
        _check_readings(parts[-1], p)
    demo = parts[0] if len(parts) == 1 else DemoArrays.concatenate(parts)
    meta = {
        key: [item for part in parts for item in part.meta.get(key, [])]
        for key in ("recovered_files", "torn_files", "robots", "file_steps")
    }
    meta["excluded_cut_short_episodes"] = sum(part.meta.get("excluded_cut_short_episodes", 0) for part in parts)
    # the recorded tasks are kept for the default view
    meta["tasks"] = [t for part in parts for t in part.meta.get("tasks", [None])]
    demo = dataclasses.replace(demo, meta={**demo.meta, **meta})
    if demo.steps == 0:
        raise LearningError(f"{', '.join(paths)}: no usable steps (every episode discarded or empty)")
    return demo


def _check_readings(demo: DemoArrays, path: Path) -> None:
    """Refuse sonar ranges and wheel commands that no robot reports or can be sent (a sonar
    byte is 0-255 in, a wheel speed at most 32767 0.1 in/s): the filter and the scaling of
    training would overflow on them and write sidecars and bundles that cannot drive."""
    sonar_names = [f"sonar_{i}" for i in range(demo.sonar_in.shape[1])]
    for values, names, limits in (
        (
            demo.sonar_in,
            sonar_names,
            (0, SONAR_MAX_IN, f"sonar ranges outside 0-{SONAR_MAX_IN} in (what a sonar reports)"),
        ),
        (
            demo.cmd,
            ["cmd_right", "cmd_left"],
            (-S16_MAX, S16_MAX, f"wheel commands beyond +-{S16_MAX} 0.1 in/s (what the protocol carries)"),
        ),
    ):
        low, high, what = limits
        bad = ~(np.isfinite(values) & (values >= low) & (values <= high))
        if bad.any():
            step, column = (int(i) for i in np.argwhere(bad)[0])
            raise LearningError(
                f"{path}: {int(bad.any(axis=1).sum())} step(s) hold {what}, first step {step}: "
                f"{names[column]} = {values[step, column]:g}; leave the file out, or correct the CSV it came "
                "from and import it again"
            )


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
    #: The recordings and CSV files trained on (``--append``'s included).
    files: tuple[str, ...]
    trained: TrainResult
    selection: SelectionResult
    #: (torn original, its complete copy or None, why no copy) for each torn recording used.
    recovered_files: tuple[tuple[str, str | None, str], ...]
    excluded_interrupted_episodes: int
    #: Robot id (``UNKNOWN_ROBOT`` for a recording that names none) -> its steps loaded and
    #: how many of them trained, in the order the robots first appear in the files.
    steps_by_robot: dict[str, dict[str, int]] = dataclasses.field(default_factory=dict)
    #: The monitor's calibration written into the bundle (the same for every seed's network:
    #: ``save_bundle(..., network_index=i)`` with it writes seed i's bundle).
    calibration: dict | None = None
    #: One line for each appended episode left out as too short to filter
    #: (``without_short_appended_episodes``).
    skipped_short_episodes: tuple[str, ...] = ()
    #: One line for each file left out as a recording already trained on (``distinct_recordings``).
    duplicate_files: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        """The training summary: ``scoutctl train --json`` and the daemon's reply."""
        result = self.selection
        return {
            "model": str(self.path),
            "files": list(self.files),
            **self.trained.summary(),
            "view": result.view,
            "view_choice": result.extra.get("view_choice"),
            # with --append: where the view and key sensors were chosen (None: from all the files)
            "chosen_from": result.extra.get("chosen_from"),
            "key_sensors": result.key_names,
            # the filter's slope tolerance in force (per second): --tolerance, or calibrated
            "tolerance": result.tolerance,
            "kept_fraction": result.kept_fraction,
            "recovered_files": [
                {"file": original, "copy": copy, "note": note} for original, copy, note in self.recovered_files
            ],
            "excluded_interrupted_episodes": self.excluded_interrupted_episodes,
            "skipped_short_episodes": list(self.skipped_short_episodes),
            "duplicate_files": list(self.duplicate_files),
            "steps_by_robot": self.steps_by_robot,
        }


def train_from_files(
    files: list[str],
    out: str,
    *,
    params: SelectionParams,
    selection: str,
    seeds: int,
    epochs: int,
    progress: bool | None = None,
    force: bool = False,
    exclude_interrupted: bool = False,
    validate_apart_from: int | None = None,
    base_share: float | None = None,
    base_files: int | None = None,
    known_inputs_rule: KnownInputsRule | None = None,
    choose_from: str = "files",
    validation_fraction: float = TrainRequest.validation_fraction,
    start_from: str | None = None,
) -> TrainOutcome:
    """Everything ``scoutctl train`` does.

    The selection is computed over all the files together, so one characteristic vector
    describes the whole training set (and, with the default view "auto", one view chosen from
    all of them). Nothing is written unless training succeeds, and
    never over an input, a file that is not a model bundle, or (unless ``force``) an existing
    bundle. A torn recording is trained on from its intact part, and its complete copy is
    written beside it (the outcome's ``recovered_files`` says where). Interrupted episodes
    are used unless ``exclude_interrupted``. ``validate_apart_from``: the files from this index on
    (the appended ones) are held out for validation on their own, apart from those before it.
    ``base_share`` with ``base_files``: the first ``base_files`` files weigh at least that share of
    the loss as a group (``train``'s ``base_share``); nothing is weighted when no file follows them.
    Each recording is trained on once: a file given twice (by path or content), or a torn file's
    recovered copy given with it, is left out after its first (``distinct_recordings``; the
    outcome's ``duplicate_files`` says which), and the counts above are of the files kept.
    ``known_inputs_rule`` with ``base_files``: the steps of the files after them at inputs the first
    ``base_files`` files already show are dropped or given the base's command (``train``'s).
    ``choose_from`` "files" with ``base_files`` and files after them: the view and key sensors are
    those the first ``base_files`` files choose alone, unless ``params`` names the key sensors
    (``train``'s ``choose_from``); the result's ``extra["chosen_from"]`` says so. ``start_from``: the
    bundle every seed's network starts from (``train``'s), read before any work and never written.
    """
    from scoutd.learning.bundle import load_bundle, save_bundle
    from scoutd.learning.monitor import calibrate_monitor
    from scoutd.learning.train import train

    out_path = check_output(out, "model", inputs=[*files, *([start_from] if start_from else [])], force=force)
    check_output_parent(out_path, "--out")  # before training: a folder it cannot write fails now, not after
    start = load_bundle(start_from) if start_from else None
    keep, duplicates = distinct_recordings(files)
    if duplicates:

        def kept_before(count: int | None) -> int | None:
            return None if count is None else sum(1 for index in keep if index < count)

        base_files, validate_apart_from = kept_before(base_files), kept_before(validate_apart_from)
        files = [files[index] for index in keep]
    demo = load_demos(files, exclude_cut_short=exclude_interrupted, recover=True)
    skipped: tuple[str, ...] = ()
    if base_files is not None and len(files) > base_files:
        demo, skipped = without_short_appended_episodes(demo, files, base_files, params)
    chosen_from: dict[str, Any] | None = None
    if choose_from == "files" and base_files is not None and len(files) > base_files and params.key_mode != "named":
        params, chosen_from = view_and_keys_of_files(demo, base_files, params)
    result = select(demo, params)
    if chosen_from is not None:
        result.extra.update(chosen_from)
    usable = demo.steps if selection == "none" else int(result.keep.sum())
    if usable < MIN_TRAINING_STEPS:
        raise LearningError(
            f"the {selection!r} selection leaves {usable} of {demo.steps} steps, fewer than the "
            f"{MIN_TRAINING_STEPS} a network needs: record more demonstrations or loosen the filter "
            "(--tolerance, --key-sensors)"
        )
    parts: tuple[int, ...] = ()
    if validate_apart_from is not None:
        cut = int(sum(demo.meta["file_steps"][:validate_apart_from]))
        # nothing before or after the cut (every appended episode left out): one part, as without
        parts = (cut,) if 0 < cut < demo.steps else ()
    weighting: dict[str, Any] = {}
    if base_files is not None and (base_share is not None or known_inputs_rule is not None):
        base_steps = int(sum(demo.meta["file_steps"][:base_files]))
        if 0 < base_steps < demo.steps:
            weighting = {"base_share": base_share, "known_inputs_rule": known_inputs_rule, "base_steps": base_steps}
    trained = train(
        demo,
        result,
        selection=selection,
        seeds=list(range(seeds)),
        epochs=epochs,
        progress=progress,
        val_parts=parts,
        val_fraction=validation_fraction,
        start_from=start,
        **weighting,
    )
    calibration = calibrate_monitor(result, trained.train_mask | trained.val_mask, demo=demo)
    path = save_bundle(out_path, trained, result, calibration)
    return TrainOutcome(
        path,
        tuple(files),
        trained,
        result,
        tuple(tuple(r) for r in demo.meta["recovered_files"]),
        int(demo.meta["excluded_cut_short_episodes"]),
        steps_by_robot(demo, trained.train_mask),
        calibration,
        skipped,
        duplicates,
    )


def without_short_appended_episodes(
    demo: DemoArrays, files: list[str], base_files: int, params: SelectionParams
) -> tuple[DemoArrays, tuple[str, ...]]:
    """``demo`` without the episodes of the appended files (those after the first ``base_files``)
    that are shorter than the filter's slope window, and a line for each left out.

    An appended recording is a hand-over the runtime recorded on its own (``--append``): one the
    person's drive into a wall ended after a second or two is too short to filter, and is left
    out rather than refusing the whole retraining. The files given are never cut: there a short
    episode stays the filter's one clear error."""
    need = min_episode_steps(params.in_steps(median_step_s(demo)))
    bounds = np.cumsum([0, *demo.meta["file_steps"]])
    drop = np.zeros(demo.steps, dtype=bool)
    notes = []
    for _, part in demo.episode_slices():
        length = part.stop - part.start
        if part.start >= bounds[base_files] and length < need:
            drop[part] = True
            file = files[int(np.searchsorted(bounds, part.start, side="right")) - 1]
            notes.append(
                f"{file}: an episode of {length} steps, shorter than the filter's slope window of {need} steps"
            )
    if not notes:
        return demo, ()
    return demo.take(~drop), tuple(notes)


def view_and_keys_of_files(
    demo: DemoArrays, base_files: int, params: SelectionParams
) -> tuple[SelectionParams, dict[str, Any]]:
    """The settings that filter all of ``demo`` in the view and on the key sensors its first
    ``base_files`` files choose alone (``train --append``'s ``choose_from`` "files"), and what the
    result should carry about that choice (``view_choice`` of the files, ``chosen_from``)."""
    cut = int(sum(demo.meta["file_steps"][:base_files]))
    base = select(demo.take(np.arange(demo.steps) < cut), params)
    fixed = dataclasses.replace(params, view=base.view, key_mode="named", key_sensor_names=tuple(base.key_names))
    said = {
        "chosen_from": f"view {base.view} and key sensors {', '.join(base.key_names)} chosen from the "
        f"{base_files} file(s) given, not the appended recordings (--choose-from all: from everything)"
    }
    if "view_choice" in base.extra:
        said["view_choice"] = base.extra["view_choice"]
    return fixed, said


def run_training(request: TrainRequest, *, progress: bool | None = None, verb: str = "train") -> TrainOutcome:
    """``train_from_files`` as a request asks for it (torch checked first; ``verb`` names the
    job in that message as the user started it)."""
    from scoutd.jobs.common import require_torch

    require_torch(verb)
    return train_from_files(
        request.all_files(),
        request.out,
        params=request.selection_params(),
        selection=request.selection,
        seeds=request.seeds,
        epochs=request.epochs,
        progress=progress,
        force=request.force,
        exclude_interrupted=request.exclude_interrupted,
        validate_apart_from=len(request.files) if request.validate_apart else None,
        base_share=request.base_share,
        base_files=len(request.files),
        choose_from=request.choose_from,
        validation_fraction=request.validation_fraction,
        known_inputs_rule=request.known_inputs_rule(),
        start_from=request.start_from,
    )
