"""The deployment files in systemd/: systemd's own tools accept them, and they agree with the code.

systemd-analyze and systemd-tmpfiles are required: a machine without them fails these tests
with a message to install systemd (CI has it); they are never skipped.
"""

from __future__ import annotations

import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from scoutd.service.config import DEFAULT_CONFIG_PATH, Config, load_config
from support import parse_unit

REPO = Path(__file__).resolve().parents[2]
SYSTEMD = REPO / "systemd"
UNIT = SYSTEMD / "scoutd.service"
HOST_UNITS = Path("/usr/lib/systemd/system")


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed; install systemd (apt-get install systemd) to check the unit files")
    return path


@pytest.fixture(scope="module")
def unit():
    return parse_unit(UNIT.read_text())


@pytest.fixture
def unit_root(tmp_path):
    """A filesystem root where verify finds the unit, its binaries and the standard targets."""
    if not HOST_UNITS.is_dir():
        pytest.fail(f"{HOST_UNITS} is missing; install systemd (apt-get install systemd)")
    root = tmp_path / "root"
    shutil.copytree(HOST_UNITS, root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    bindir = root / "usr/bin"
    bindir.mkdir(parents=True)
    for name in ("scoutd", "scoutctl"):  # stand-ins: verify checks they exist and are executable
        fake = bindir / name
        fake.write_text("#!/bin/sh\nexit 0\n")
        fake.chmod(0o755)
    return root


def install_unit(root: Path, text: str) -> None:
    (root / "etc/systemd/system/scoutd.service").write_text(text)


def analyze(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([tool("systemd-analyze"), *args], capture_output=True, text=True, timeout=60)


# -- systemd's verdict -----------------------------------------------------------------------------
def test_verify_is_clean(unit_root):
    install_unit(unit_root, UNIT.read_text())
    result = analyze("verify", f"--root={unit_root}", "scoutd.service")
    assert result.stderr == ""
    assert result.returncode == 0


def test_verify_would_catch_a_mistake(unit_root):
    install_unit(unit_root, UNIT.read_text().replace("WatchdogSec=", "WatchdogSecs="))
    result = analyze("verify", f"--root={unit_root}", "scoutd.service")
    assert "Unknown key 'WatchdogSecs'" in result.stderr


def test_verify_would_catch_a_missing_binary(unit_root):
    install_unit(unit_root, UNIT.read_text())
    (unit_root / "usr/bin/scoutd").unlink()
    result = analyze("verify", f"--root={unit_root}", "scoutd.service")
    assert result.returncode != 0 and "/usr/bin/scoutd" in result.stderr


def exposure(root: Path) -> float:
    result = analyze("security", "--offline=yes", f"--root={root}", "scoutd.service")
    match = re.search(r"Overall exposure level for scoutd\.service:\s*([0-9.]+)", result.stdout)
    assert match, f"no exposure level in systemd-analyze security output:\n{result.stdout}\n{result.stderr}"
    return float(match[1])


def test_security_exposure_at_most_4(unit_root):
    install_unit(unit_root, UNIT.read_text())
    assert exposure(unit_root) <= 4.0


def test_security_score_reads_the_unit(unit_root):
    # The same unit stripped of its sandbox must score worse, or the figure above means nothing.
    kept = [
        line
        for line in UNIT.read_text().splitlines()
        if not re.match(r"(Protect|Private|Restrict|System|Capability|NoNew|Lock|Memory|IPAddress|Device)", line)
    ]
    install_unit(unit_root, "\n".join(kept) + "\n")
    assert exposure(unit_root) > 4.0


# -- what the unit promises -------------------------------------------------------------------------
def test_service_type_watchdog_and_restart(unit):
    service = unit["Service"]
    assert service["Type"] == ["notify"] and service["NotifyAccess"] == ["main"]
    assert service["WatchdogSec"] == ["2"] and service["Restart"] == ["on-failure"]
    assert float(service["TimeoutStopSec"][0]) >= 15
    assert "StartLimitIntervalSec" in unit["Unit"] and "StartLimitBurst" in unit["Unit"]
    assert service["ExecStopPost"] == ["-/usr/bin/scoutctl stop-robot --robot /dev/scout"]


def test_service_user_and_sandbox(unit):
    service = unit["Service"]
    assert (service["User"], service["Group"]) == (["scoutd"], ["scoutd"])
    assert "dialout" in service["SupplementaryGroups"][0].split()
    assert service["CapabilityBoundingSet"] == [""]
    assert service["ProtectSystem"] == ["strict"] and service["DevicePolicy"] == ["closed"]
    assert "/dev/scout rw" in service["DeviceAllow"]
    assert "PrivateDevices" not in service  # it would hide the serial port
    assert service["RestrictAddressFamilies"] == ["AF_UNIX AF_CAN AF_NETLINK"]
    assert service["IPAddressDeny"] == ["any"] and service["UMask"] == ["0027"]


def syscall_group(name: str) -> set[str]:
    """The system calls of ``@name`` as systemd-analyze lists them, nested groups expanded."""
    done = subprocess.run(
        [tool("systemd-analyze"), "syscall-filter", "--no-pager", name], capture_output=True, text=True, check=True
    )
    calls: set[str] = set()
    for line in done.stdout.splitlines()[1:]:
        word = line.strip()
        if not word or word.startswith("#"):
            continue
        calls |= syscall_group(word) if word.startswith("@") else {word}
    return calls


def test_the_system_call_filter_lets_the_daemon_give_its_socket_to_group_scout(unit):
    """Found by a user: ~@privileged took @chown with it, so the socket stayed root's group
    and members of scout could not connect. Lines apply in order, each adding or removing."""
    allowed: set[str] = set()
    for line in unit["Service"]["SystemCallFilter"]:
        remove = line.startswith("~")
        for word in line.lstrip("~").split():
            calls = syscall_group(word) if word.startswith("@") else {word}
            allowed = allowed - calls if remove else allowed | calls
    assert {"chown", "fchown", "fchownat"} <= allowed
    assert not {"mount", "reboot", "init_module", "settimeofday"} & allowed  # still no privileged calls


def test_unit_agrees_with_the_default_config(unit):
    service = unit["Service"]
    defaults = Config()
    assert service["ExecStart"] == [f"/usr/bin/scoutd --config {DEFAULT_CONFIG_PATH}"]
    assert defaults.paths.state_dir == "/var/lib/" + service["StateDirectory"][0]
    assert defaults.paths.runtime_dir == "/run/" + service["RuntimeDirectory"][0]
    assert defaults.socket.path.startswith(defaults.paths.runtime_dir + "/")
    assert service["ReadWritePaths"] == [defaults.paths.state_dir]
    assert defaults.robot.url == "/dev/scout"
    assert defaults.socket.group in service["SupplementaryGroups"][0].split()


def test_watchdog_covers_the_control_loop(unit):
    # The pinger pings every half WatchdogSec; the slowest allowed loop must tick well inside it.
    watchdog_s = float(unit["Service"]["WatchdogSec"][0])
    config = load_config(SYSTEMD / "scoutd.toml")
    assert 1.0 / config.loop.rate_hz < watchdog_s / 2


def test_memory_deny_write_execute_lets_the_policy_train(unit):
    """The unit enforces W^X; the project's MLP must train and run under it.

    PR_SET_MDWE (Linux 6.3+) is the kernel's own form of the same rule.
    """
    assert unit["Service"]["MemoryDenyWriteExecute"] == ["yes"]
    program = """
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN
    sys.exit(f"PR_SET_MDWE failed (errno {ctypes.get_errno()}): this kernel cannot check W^X; Linux 6.3+ needed")
import mmap
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
    sys.exit("W^X was not enforced")
except OSError:
    pass
import torch
from scoutd.learning.model import build_mlp
torch.manual_seed(0)
net = build_mlp([9, 6, 2])
opt = torch.optim.Adam(net.parameters(), lr=0.01)
x = torch.randn(256, 9, dtype=torch.float64)
y = torch.randn(256, 2, dtype=torch.float64)
for _ in range(20):
    opt.zero_grad()
    loss = ((net(x) - y) ** 2).mean()
    loss.backward()
    opt.step()
with torch.no_grad():
    out = net(torch.zeros(1, 9, dtype=torch.float64))
assert out.shape == (1, 2) and torch.isfinite(out).all()
print("trained under W^X")
"""
    result = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert result.returncode == 0, result.stderr or result.stdout
    assert result.stdout.strip() == "trained under W^X"


# -- tmpfiles -----------------------------------------------------------------------------------------
def test_tmpfiles_creates_the_directories_as_the_unit_does(tmp_path, unit):
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc/passwd").write_text("root:x:0:0::/root:/bin/sh\nscoutd:x:990:990::/var/lib/scoutd:/usr/sbin/nologin\n")
    (root / "etc/group").write_text("root:x:0:\nscoutd:x:990:\n")
    result = subprocess.run(
        [tool("systemd-tmpfiles"), "--create", f"--root={root}", str(SYSTEMD / "scoutd.tmpfiles")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0 and result.stderr == "", result.stderr
    service = unit["Service"]
    for directory, mode_key in (("run/scoutd", "RuntimeDirectoryMode"), ("var/lib/scoutd", "StateDirectoryMode")):
        st = (root / directory).stat()
        assert stat.S_ISDIR(st.st_mode)
        assert stat.S_IMODE(st.st_mode) == int(service[mode_key][0], 8), directory
        assert (st.st_uid, st.st_gid) == (990, 990), directory
        assert not stat.S_IMODE(st.st_mode) & stat.S_IWOTH


# -- udev -----------------------------------------------------------------------------------------------
_UDEV_PAIR = re.compile(r'\s*([A-Z_]+)(\{[^}]+\})?\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*')
_MATCH_KEYS = {"SUBSYSTEM", "KERNEL", "ATTRS", "ATTR", "ENV", "SUBSYSTEMS", "DRIVERS"}
_ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "ENV", "OWNER", "TAG"}


def udev_rules(text: str) -> list[dict[str, str]]:
    """Each rule line as {"KEY{attr}op": value}; raises AssertionError on a malformed pair."""
    rules = []
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        rule = {}
        for part in line.split(","):
            match = _UDEV_PAIR.fullmatch(part)
            assert match, f'line {number}: {part!r} is not KEY=="value" or KEY="value"'
            key, attr, op, value = match.groups()
            assert key in (_MATCH_KEYS if op in ("==", "!=") else _ASSIGN_KEYS), f"line {number}: {key}{op}"
            rule[f"{key}{attr or ''}{op}"] = value
        rules.append(rule)
    return rules


def test_udev_rule_names_the_usual_adapters():
    text = (SYSTEMD / "99-scout.rules").read_text()
    rules = udev_rules(text)
    adapters = {(r["ATTRS{idVendor}=="], r["ATTRS{idProduct}=="]) for r in rules}
    assert adapters == {("0403", "6001"), ("067b", "2303"), ("1a86", "7523")}
    for rule in rules:
        assert rule["SUBSYSTEM=="] == "tty"
        assert (rule["SYMLINK+="], rule["GROUP="], rule["MODE="]) == ("scout", "dialout", "0660")
    commented = [line.lstrip("#") for line in text.splitlines() if line.startswith("#SUBSYSTEM")]
    [tty_s0] = udev_rules("\n".join(commented))
    assert tty_s0["KERNEL=="] == "ttyS0" and tty_s0["SYMLINK+="] == "scout"


def test_udev_parser_rejects_a_malformed_line():
    with pytest.raises(AssertionError, match="line 1"):
        udev_rules('SUBSYSTEM=="tty", SYMLINK+=scout\n')
