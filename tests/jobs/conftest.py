"""A short simulated demonstration, recorded once through the demo job, for the file jobs' tests."""

from __future__ import annotations

import pytest

from scoutd.jobs.common import RobotChoice
from scoutd.jobs.demo import DemoRequest, record_demonstrations


@pytest.fixture(scope="session")
def short_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("jobs-demo")
    request = DemoRequest(input="scripted", episodes=2, episode_time=15.0, reset_time=0.0, out=str(out))
    return record_demonstrations(request, RobotChoice(sim=True, seed=5), data=None).file
