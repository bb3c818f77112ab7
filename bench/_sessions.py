"""Shared by the learning benches: scripted demonstration sessions recorded in virtual time.

Owns: recording one session of the scripted demonstrator (task, world, seed, style, episodes x
seconds) exactly as ``scoutctl demo --sim`` does (same seeds for the simulator and the person,
same recorder), reusing a recording already in the folder, and recording many in two worker
processes. Must never: filter, score or tune anything.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import NamedTuple

os.environ.setdefault("OMP_NUM_THREADS", "1")


class SessionJob(NamedTuple):
    task: str
    world: str
    seed: int
    style: str
    episodes: int
    episode_time_s: float
    out_dir: str


def record(job: SessionJob) -> str:
    """The session's .mcap path, recorded now unless the folder already holds one."""
    from scoutd.jobs.demo import DemoRequest, record_session
    from scoutd.robot import open_robot, sim_url
    from scoutd.runtime.sources import ScriptedSource
    from sim_backend.demonstrators import make_demonstrator
    from sim_backend.world import Pose, World

    existing = sorted(Path(job.out_dir).glob("*.mcap"))
    if existing:
        return str(existing[0])
    Path(job.out_dir).mkdir(parents=True, exist_ok=True)
    world = World.load(job.world)
    start = world.task_start(job.task)
    robot = open_robot(sim_url(job.world, seed=job.seed))
    try:
        source = ScriptedSource(
            lambda n: make_demonstrator(job.task, world, job.seed * 1000 + n, style=job.style),
            lambda: Pose(*robot.true_pose()),
        )
        path = record_session(
            robot,
            source,
            DemoRequest(
                task=job.task, episodes=job.episodes, episode_time=job.episode_time_s, reset_time=3.0, rate=10.0
            ),
            out_dir=Path(job.out_dir),
            input_name="scripted",
            world_name=job.world,
            reset_hook=lambda _e: robot.sim.robot.place(start),
        ).file
    finally:
        robot.close()
    return str(path)


def record_all(jobs: list[SessionJob], workers: int = 2) -> list[str]:
    """Record (or reuse) every job, in order, on ``workers`` processes."""
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(record, jobs))
