"""One permission mode for every kind of user data file: recordings, recovered copies,
selection sidecars, model bundles and the requests log are all created 0644 less the umask
(scoutd.durable.USER_DATA_MODE), so a tighter umask makes all of them tighter alike."""

from __future__ import annotations

import os
import stat

import pytest
from _record_worker import SESSION_META, realistic_step

from scoutd import cli
from scoutd.durable import USER_DATA_MODE, atomic_write
from scoutd.learning.bundle import save_bundle
from scoutd.learning.selection import save_sidecar, select
from scoutd.learning.train import train
from scoutd.runtime.recorder import Recorder
from scoutd.runtime.recording import load_demo_arrays, open_recording
from scoutd.runtime.requests import RequestsLog


@pytest.fixture(params=[0o022, 0o027, 0o077], ids=lambda umask: f"umask{umask:03o}")
def umask(request):
    previous = os.umask(request.param)
    yield request.param
    os.umask(previous)


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A simulated demo, its selection and a one-epoch model, made once (modes are set when
    the files are saved, below, not here)."""
    folder = tmp_path_factory.mktemp("demo")
    assert (
        cli.main(
            [
                "demo",
                "--sim",
                "--task",
                "wall-follow-left",
                "--episodes",
                "2",
                "--episode-time",
                "6",
                "--reset-time",
                "0.5",
                "--seed",
                "2",
                "--out",
                str(folder),
            ]
        )
        == 0
    )
    (recording,) = folder.glob("*.mcap")
    demo = load_demo_arrays(recording)
    selection = select(demo)
    return recording, selection, train(demo, selection, seeds=[0], epochs=1, progress=False)


def _write_every_kind(folder, session) -> dict[str, os.PathLike]:
    demo_recording, selection, trained = session
    recording = folder / "session.mcap"
    with Recorder(recording, SESSION_META) as recorder:
        recorder.begin_episode()
        recorder.write_step(realistic_step(0))
    sidecar = save_sidecar(selection, recording)
    model = save_bundle(folder / "model.pt", trained, selection)
    requests = RequestsLog(folder / "requests.jsonl")
    requests.open_request(kind="novelty", host_monotonic_s=1.0, pose=None, sensor_history=[], model=str(model))
    torn = folder / "torn.mcap"
    torn.write_bytes(demo_recording.read_bytes()[:-200])
    recovered = open_recording(torn, recover=True).recovered_path
    return {
        "recording": recording,
        "sidecar": sidecar,
        "model": model,
        "requests log": requests.path,
        "recovered recording": recovered,
    }


def test_every_kind_of_user_data_file_gets_the_one_mode_less_the_umask(tmp_path, session, umask):
    files = _write_every_kind(tmp_path, session)
    expected = USER_DATA_MODE & ~umask
    assert {kind: oct(_mode(path)) for kind, path in files.items()} == {kind: oct(expected) for kind in files}


def test_the_one_mode_is_readable_by_others_as_users_expect_of_their_files():
    assert USER_DATA_MODE == 0o644


def test_a_replaced_file_takes_the_mode_too(tmp_path):
    target = tmp_path / "model.pt"
    target.write_bytes(b"old")
    os.chmod(target, 0o600)
    previous = os.umask(0o022)
    try:
        atomic_write(target, lambda stream: stream.write(b"new"))
    finally:
        os.umask(previous)
    assert _mode(target) == 0o644 and target.read_bytes() == b"new"
