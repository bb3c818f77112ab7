"""The filter job: its request names the option it refuses, and its runner writes a sidecar per
file, reports each through a ``filtered`` event and returns a typed result per file."""

from __future__ import annotations

import dataclasses
import json

import pytest

from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.learning import FilterRequest, FilterResult, run_filter
from scoutd.jobs.request import RequestError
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
