"""Job requests: defaults once, validated once, a JSON form that refuses what it does not know."""

from __future__ import annotations

import pytest

from scoutd.jobs.demo import DemoRequest
from scoutd.jobs.learning import TrainRequest
from scoutd.jobs.policy_run import RunRequest
from scoutd.jobs.request import RequestError


def test_a_request_round_trips_through_its_json_form():
    request = TrainRequest(files=("a.mcap", "b.mcap"), out="m.safetensors", seeds=2, view="raw")
    assert TrainRequest.from_json(request.to_json()) == request


@pytest.mark.parametrize(
    "payload, option",
    [
        ({"episodes": 0}, "--episodes"),
        ({"episode_time": -1.0}, "--episode-time"),
        ({"task": "dance"}, "--task"),
        ({"input": "telepathy"}, "--input"),
        ({"rate": 500.0}, "--rate"),
    ],
)
def test_a_bad_value_is_refused_naming_the_option(payload, option):
    with pytest.raises(RequestError) as caught:
        DemoRequest.from_json(payload)
    assert caught.value.option == option and str(caught.value).startswith(option)


@pytest.mark.parametrize(
    "payload, field",
    [
        ({"episodes": "3"}, "episodes"),
        ({"episodes": 2.5}, "episodes"),
        ({"episodes": True}, "episodes"),
        ({"episode_time": "long"}, "episode_time"),
    ],
)
def test_a_wrong_type_is_refused_naming_the_field(payload, field):
    with pytest.raises(RequestError, match=rf"^{field}: must be"):
        DemoRequest.from_json(payload)


def test_an_unknown_key_is_refused_naming_it():
    with pytest.raises(RequestError, match=r"^speed: unknown field"):
        RunRequest.from_json({"model": "m.safetensors", "speed": 2})


def test_the_socket_form_takes_only_the_socket_fields():
    with pytest.raises(RequestError, match=r"^rate: unknown field"):
        DemoRequest.from_json({"rate": 5.0}, only=DemoRequest.SOCKET_FIELDS)
    assert DemoRequest.from_json({"episodes": 2}, only=DemoRequest.SOCKET_FIELDS).episodes == 2


def test_requests_are_frozen():
    with pytest.raises(AttributeError):
        DemoRequest().episodes = 5  # type: ignore[misc]  # the point: assignment must fail


def test_a_run_needs_a_model_and_key_options_exclude_each_other():
    with pytest.raises(RequestError, match="model"):
        RunRequest(model="")
    with pytest.raises(RequestError, match="--key-threshold"):
        TrainRequest(out="m", key_threshold=2.0, key_sensors=3)
