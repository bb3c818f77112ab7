"""With credentials configured (Zenoh user/password, and mutual TLS with certificates made here),
a peer without them cannot join, read recordings, install a model, or stop anything, while the
authorised workstation can."""

from __future__ import annotations

import hashlib
import os
import subprocess

import pytest
from fleet_support import Fleet, wait_for

from scoutd.fleet.config import FleetSettings
from scoutd.fleet.workstation import FleetClient


def password_file(path, entries: dict[str, str]):
    path.write_text("".join(f"{user}:{password}\n" for user, password in entries.items()))
    os.chmod(path, 0o600)
    return str(path)


def make_ca_and_certificate(folder, name: str) -> dict[str, str]:
    """A certificate authority and one certificate for 127.0.0.1 it signed (openssl CLI)."""
    return make_certificates(folder, name, ("127.0.0.1",))["127.0.0.1"]


def make_certificates(folder, ca_name: str, common_names) -> dict[str, dict[str, str]]:
    """A certificate authority and, per common name, a certificate for 127.0.0.1 it signed."""
    folder.mkdir(parents=True)

    def openssl(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=folder)

    openssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        f"/CN={ca_name}-ca",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
    )
    (folder / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    made = {}
    for n, common_name in enumerate(common_names):
        key, request, certificate = f"node{n}.key", f"node{n}.csr", f"node{n}.pem"
        openssl("req", "-newkey", "rsa:2048", "-nodes", "-subj", f"/CN={common_name}", "-keyout", key, "-out", request)
        openssl(
            "x509",
            "-req",
            "-in",
            request,
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
            "-out",
            certificate,
        )
        os.chmod(folder / key, 0o600)
        made[common_name] = {
            "tls_root_ca": str(folder / "ca.pem"),
            "tls_certificate": str(folder / certificate),
            "tls_private_key": str(folder / key),
        }
    return made


def assert_outsider_gets_nothing(fleet: Fleet, outsider: FleetClient, artefacts, tmp_path) -> None:
    _, _, model = artefacts
    assert outsider.peer_count() == 0  # cannot join
    assert outsider.status() == []
    assert outsider.catalogs() == {}  # cannot read recordings
    assert outsider.pull(tmp_path / "stolen").fetched == 0
    assert not any((tmp_path / "stolen").rglob("*.mcap"))
    data = model.read_bytes()
    result = outsider.install("scout-1", model.name, data, hashlib.sha256(data).hexdigest())
    assert not result.installed and "did not answer" in result.reason  # cannot install a model
    assert "error" in outsider.command("scout-2", "stop")  # cannot stop anything
    for robot in fleet.robots:
        state = robot.ask("state")
        assert state["models"] == [] and state["stops"] == 0


def assert_insider_gets_everything(fleet: Fleet, tmp_path) -> None:
    client = fleet.workstation()
    assert client.peer_count() == len(fleet.robots)
    assert client.command("scout-2", "stop")["result"] == "stopped"
    assert fleet.robots[1].ask("state")["stops"] == 1
    assert client.pull(tmp_path / "pulled").fetched == 3 * len(fleet.robots)


@pytest.fixture
def outsiders():
    made = []
    yield made
    for client in made:
        client.close()


def test_user_password_keeps_out_a_peer_without_them_or_with_a_wrong_one(tmp_path, artefacts, outsiders):
    secrets = password_file(tmp_path / "fleet-passwords", {"robot": "r0b0t-pw", "workstation": "w0rk-pw"})
    fleet = Fleet(
        tmp_path / "fleet",
        artefacts,
        common={"user": "robot", "password_file": secrets},
        workstation={"user": "workstation", "password_file": secrets},
    )
    try:
        targets = tuple(robot.settings.listen[0] for robot in fleet.robots)
        nobody = FleetClient(FleetSettings("nobody", connect=targets))
        outsiders.append(nobody)
        assert_outsider_gets_nothing(fleet, nobody, artefacts, tmp_path / "nobody")
        guesses = password_file(tmp_path / "guesses", {"workstation": "guess"})
        guesser = FleetClient(FleetSettings("guesser", connect=targets, user="workstation", password_file=guesses))
        outsiders.append(guesser)
        assert_outsider_gets_nothing(fleet, guesser, artefacts, tmp_path / "guesser")
        assert_insider_gets_everything(fleet, tmp_path)
    finally:
        fleet.close()


def test_mutual_tls_keeps_out_a_peer_without_a_certificate_of_the_fleet(tmp_path, artefacts, outsiders):
    ours = make_ca_and_certificate(tmp_path / "ours", "fleet")
    theirs = make_ca_and_certificate(tmp_path / "theirs", "other")
    secrets = password_file(tmp_path / "fleet-passwords", {"robot": "r0b0t-pw", "workstation": "w0rk-pw"})
    fleet = Fleet(
        tmp_path / "fleet",
        artefacts,
        common={"user": "robot", "password_file": secrets, **ours},
        workstation={"user": "workstation", "password_file": secrets, **ours},
    )
    try:
        targets = tuple(robot.settings.listen[0] for robot in fleet.robots)
        assert all(t.startswith("tls/") for t in targets)
        plain = FleetClient(
            FleetSettings(
                "plain", connect=tuple("tcp/" + t[4:] for t in targets), user="workstation", password_file=secrets
            )
        )
        outsiders.append(plain)
        assert_outsider_gets_nothing(fleet, plain, artefacts, tmp_path / "plain")
        # The password is right, the certificate is from another authority.
        forged = FleetClient(
            FleetSettings("forged", connect=targets, user="workstation", password_file=secrets, **theirs)
        )
        outsiders.append(forged)
        assert_outsider_gets_nothing(fleet, forged, artefacts, tmp_path / "forged")
        assert_insider_gets_everything(fleet, tmp_path)
    finally:
        fleet.close()


def assert_only_operators_install_or_stop(fleet: Fleet, member: FleetClient, artefacts, tmp_path) -> None:
    """``member`` is authenticated but not in fleet.operators: it reads, it cannot install or stop."""
    _, _, model = artefacts
    assert wait_for(lambda: len([r for r in member.status() if not r.stale]) == len(fleet.robots))  # reads status
    assert member.pull(tmp_path / "read").fetched == 3 * len(fleet.robots)  # and recordings
    data = model.read_bytes()
    refused = member.install("scout-1", model.name, data, hashlib.sha256(data).hexdigest())
    assert not refused.installed and "fleet.operators" in refused.reason
    assert "fleet.operators" in member.command("scout-2", "stop")["error"]
    for robot in fleet.robots:
        state = robot.ask("state")
        assert state["models"] == [] and state["stops"] == 0
    member.close()
    operator = fleet.workstation()
    assert operator.command("scout-2", "stop")["result"] == "stopped"
    assert [r.installed for r in operator.push(model, ["scout-1"])] == [True]
    assert fleet.robots[0].ask("state")["models"] == [model.name]


def test_only_the_operators_named_by_user_may_install_or_stop_and_other_members_still_read(
    tmp_path, artefacts, outsiders
):
    secrets = password_file(tmp_path / "fleet-passwords", {"robot": "r-pw", "workstation": "w-pw", "intern": "i-pw"})
    fleet = Fleet(
        tmp_path / "fleet",
        artefacts,
        # A robot knows a peer's user name only on a link that peer opened.
        workstation_connects=True,
        common={"user": "robot", "password_file": secrets, "operators": ("workstation",)},
        workstation={"user": "workstation", "password_file": secrets},
    )
    try:
        intern = FleetClient(
            FleetSettings("intern", **fleet.workstation_endpoints(), user="intern", password_file=secrets)
        )
        outsiders.append(intern)
        assert_only_operators_install_or_stop(fleet, intern, artefacts, tmp_path / "intern")
    finally:
        fleet.close()


def test_only_the_operators_named_by_certificate_may_install_or_stop(tmp_path, artefacts, outsiders):
    certificates = make_certificates(tmp_path / "ca", "fleet", ("scout", "workstation", "intern"))
    fleet = Fleet(
        tmp_path / "fleet",
        artefacts,
        common={**certificates["scout"], "operators": ("workstation",)},  # robots connect to the workstation
        workstation=certificates["workstation"],
    )
    try:
        intern = FleetClient(FleetSettings("intern", **fleet.workstation_endpoints(), **certificates["intern"]))
        outsiders.append(intern)
        assert_only_operators_install_or_stop(fleet, intern, artefacts, tmp_path / "intern")
    finally:
        fleet.close()
