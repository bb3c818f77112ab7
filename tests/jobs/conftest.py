"""A short simulated demonstration, recorded once through the demo job, for the file jobs' tests."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from scoutd.jobs.common import RobotChoice
from scoutd.jobs.demo import DemoRequest, record_demonstrations


def _record_short_demo(out: Path) -> Path:
    request = DemoRequest(input="scripted", episodes=2, episode_time=15.0, reset_time=0.0, out=str(out))
    return record_demonstrations(request, RobotChoice(sim=True, seed=5), data=None).file


@pytest.fixture(scope="session")
def short_demo(tmp_path_factory):
    return _record_short_demo(tmp_path_factory.mktemp("jobs-demo"))


@pytest.fixture
def short_demo_again(tmp_path_factory):
    """``short_demo_again(path)`` records ``short_demo``'s demonstration once more at ``path``:
    the same steps (the scripted run is the same every time) in another recording. A byte copy
    would not do: training uses a file given twice, or its content, once."""

    def record(path: Path) -> Path:
        shutil.move(_record_short_demo(tmp_path_factory.mktemp("jobs-demo-again")), path)
        return path

    return record
