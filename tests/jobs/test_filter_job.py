"""The filter job: its request names the option it refuses, and its runner writes a sidecar per
file, reports each through a ``filtered`` event and returns a typed result per file."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.learning import FilterRequest, FilterResult, run_filter
from scoutd.jobs.request import RequestError
from scoutd.learning.errors import LearningError
from scoutd.learning.selection import load_sidecar, sidecar_path
from scoutd.outputs import OutputRefusedError


@pytest.mark.parametrize(
    "changes, option",
    [
        ({"files": ()}, "FILE"),
        ({"key_sensors": 0}, "--key-sensors"),
        ({"smoothing": "median"}, "--smoothing"),
        ({"slope_window": 1}, "--slope-window"),
        ({"key_threshold": 2.0, "key_sensors": 2}, "--key-threshold"),
        ({"key_sensor_names": ("sonar_4",)}, "--key-sensor"),
        ({"key_sensor_names": ("sonar_4",), "view": "auto"}, "--key-sensor"),
        ({"key_sensor_names": ("sonar_4",), "view": "raw", "key_sensors": 1}, "--key-sensor"),
    ],
)
def test_a_bad_filter_request_names_the_option(changes, option):
    with pytest.raises(RequestError) as caught:
        FilterRequest(**{"files": ("d.mcap",), **changes})
    assert caught.value.option == option


def test_the_filter_writes_a_sidecar_per_file_and_reports_each_as_it_is_done(short_demo, tmp_path):
    demo = tmp_path / short_demo.name
    demo.write_bytes(short_demo.read_bytes())
    events = []
    request = FilterRequest(files=(str(demo),), plot=str(tmp_path / "figures"), view="raw")
    (result,) = run_filter(request, listeners=Listeners([CallbackListener(events.append)]))

    assert isinstance(result, FilterResult) and result.file == str(demo)
    assert [e.kind for e in events] == ["filtered"] and events[0].detail["result"] is result
    assert result.sidecar == sidecar_path(demo) and result.replaced is None
    sidecar = load_sidecar(result.sidecar)
    assert sidecar.view == result.view == "raw" and list(result.key_sensors) == sidecar.key_names
    assert 0.0 < result.kept_fraction <= 1.0 and result.steps == sum(e["steps"] for e in result.episodes)
    assert set(result.masks) == {str(e["episode"]) for e in result.episodes}
    assert len(result.plots) == 2 and all(p.endswith(".png") for p in result.plots)
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.view = "pairs"  # type: ignore[misc]  # the point: results are frozen
    as_json = json.loads(json.dumps(result.to_json()))
    assert {
        "file",
        "sidecar",
        "view",
        "replaced",
        "key_sensors",
        "characteristic_vector",
        "tolerance",
        "kept_fraction",
        "episodes",
        "scores",
        "view_choice",
        "plots",
        "masks",
        "selection",
    } <= set(as_json)

    (again,) = run_filter(FilterRequest(files=(str(demo),)))
    assert again.replaced and again.replaced.startswith("view raw, key sensors ")  # what it replaced


def test_every_output_is_checked_before_the_first_sidecar_is_written(short_demo, tmp_path):
    first, second = tmp_path / "a.mcap", tmp_path / "b.mcap"
    first.write_bytes(short_demo.read_bytes())
    second.write_bytes(short_demo.read_bytes())
    sidecar_path(second).write_text("not ours")
    with pytest.raises(OutputRefusedError):
        run_filter(FilterRequest(files=(str(first), str(second))))
    assert not sidecar_path(first).exists() and sidecar_path(second).read_text() == "not ours"


@pytest.fixture
def filtered_once(short_demo, tmp_path):
    """A copy of the demo with a sidecar of another method's, as an earlier filter left it."""
    demo = tmp_path / "good.mcap"
    demo.write_bytes(short_demo.read_bytes())
    run_filter(FilterRequest(files=(str(demo),), method="paper"))
    return demo, sidecar_path(demo).read_bytes()


def test_a_file_that_cannot_be_read_leaves_every_sidecar_and_figure_unwritten(filtered_once, tmp_path):
    """Found by a user audit: the good file's sidecar was replaced, then the random bytes failed."""
    from scoutd.runtime.recording import RecordingError

    demo, before = filtered_once
    noise = tmp_path / "noise.mcap"
    noise.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(RecordingError, match="noise.mcap: not a readable MCAP recording"):
        run_filter(FilterRequest(files=(str(demo), str(noise)), plot=str(tmp_path / "figures")))
    assert sidecar_path(demo).read_bytes() == before
    assert not sidecar_path(noise).exists() and not (tmp_path / "figures").exists()


def test_a_figure_folder_that_cannot_be_made_is_refused_before_any_sidecar(filtered_once):
    """Found by a user audit: the sidecar was replaced, then a raw '[Errno 1] Operation not
    permitted'. /sys refuses a new folder to every user, root included."""
    demo, before = filtered_once
    with pytest.raises(OutputRefusedError, match="/sys/kernel/x: cannot make this folder for the figures"):
        run_filter(FilterRequest(files=(str(demo),), plot="/sys/kernel/x"))
    assert sidecar_path(demo).read_bytes() == before


def test_a_folder_that_cannot_be_written_is_refused_before_any_output(filtered_once, tmp_path, monkeypatch):
    import tempfile

    from scoutd.jobs import common

    demo, before = filtered_once
    figures = tmp_path / "figures"
    refused: set[Path] = set()
    real = tempfile.TemporaryFile

    def refusing(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) in refused:
            raise PermissionError(13, "Permission denied")
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(common.tempfile, "TemporaryFile", refusing)
    for folder, message in (
        (figures, "figures: cannot write in this folder for the figures .*: Permission denied"),
        (tmp_path, "cannot write in this folder for the selection sidecars"),
    ):
        refused.clear()
        refused.add(folder)
        with pytest.raises(OutputRefusedError, match=message):
            run_filter(FilterRequest(files=(str(demo),), plot=str(figures)))
        assert sidecar_path(demo).read_bytes() == before
        assert not figures.exists()  # never made, or the folder it made went again


def test_a_figure_that_fails_to_draw_leaves_every_sidecar_as_it_was(filtered_once, tmp_path, monkeypatch):
    from scoutd.reports import filter_plots

    demo, before = filtered_once

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(filter_plots, "plot_selection_trajectory", broken)
    with pytest.raises(LearningError, match="good-selection.png: cannot write the figure: No space left on device"):
        run_filter(FilterRequest(files=(str(demo),), plot=str(tmp_path / "figures")))
    assert sidecar_path(demo).read_bytes() == before
