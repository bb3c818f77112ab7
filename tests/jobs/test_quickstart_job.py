"""The quickstart job: its request names the option it refuses, and its runner composes the
other jobs in five stages, each announced by a ``step`` event and closed by a ``step_done``
event carrying that stage's typed result."""

from __future__ import annotations

import json

import pytest

from scoutd.jobs.demo import DemoResult
from scoutd.jobs.drive import DriveResult
from scoutd.jobs.events import CallbackListener, Listeners
from scoutd.jobs.learning import FilterResult, TrainOutcome
from scoutd.jobs.quickstart import RUN_WORLDS, QuickstartRequest, QuickstartRun, run_quickstart
from scoutd.jobs.request import RequestError
from scoutd.outputs import OutputRefusedError
from scoutd.userdata import data_layout


@pytest.mark.parametrize(
    "changes, option",
    [
        ({"episodes": 0}, "--episodes"),
        ({"episode_time": 0.0}, "--episode-time"),
        ({"seeds": 0}, "--seeds"),
        ({"epochs": -1}, "--epochs"),
    ],
)
def test_a_bad_quickstart_request_names_the_option(changes, option):
    with pytest.raises(RequestError) as caught:
        QuickstartRequest(**changes)
    assert caught.value.option == option


def test_the_quickstart_runs_its_five_stages_in_order_with_a_typed_result_each(tmp_path):
    data = data_layout(str(tmp_path / "data"))
    events = []
    request = QuickstartRequest(out=str(tmp_path / "qs"), episodes=1, episode_time=20.0, seeds=1, epochs=3)
    result = run_quickstart(request, data=data, listeners=Listeners([CallbackListener(events.append)]))

    steps = [e.detail["stage"] for e in events if e.kind == "step"]
    assert steps == [1, 2, 3, 4, 5]
    done = [(e.detail["stage"], type(e.detail["result"])) for e in events if e.kind == "step_done"]
    assert done == [
        (1, DriveResult),
        (2, DemoResult),
        (3, FilterResult),
        (4, TrainOutcome),
        *[(5, QuickstartRun)] * len(RUN_WORLDS),
    ]
    # each stage's own events reach the quickstart's listeners, inside its stage
    kinds_in_stage = {}
    stage = 0
    for e in events:
        stage = e.detail["stage"] if e.kind == "step" else stage
        kinds_in_stage.setdefault(stage, set()).add(e.kind)
    assert "leg" in kinds_in_stage[1] and "episode" in kinds_in_stage[2] and "filtered" in kinds_in_stage[3]

    assert result.model.exists() and result.train.path == result.model and result.filter.file == str(result.demo.file)
    assert [run.world for run in result.runs] == list(RUN_WORLDS)
    assert all(run.plot.exists() and run.plot.is_relative_to(result.out / "figures") for run in result.runs)
    assert result.requests == data.requests
    as_json = json.loads(json.dumps(result.to_json(), default=float))
    assert set(as_json) == {"out", "model", "requests", "drive", "demo", "filter", "train", "runs"}
    assert as_json["train"]["model"] == str(result.model)

    with pytest.raises(OutputRefusedError, match="--force"):  # the same folder again: only when asked
        run_quickstart(request, data=data)
