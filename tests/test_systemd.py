"""The systemd unit, sysusers and udev files: systemd's own tools judge them."""

from __future__ import annotations

import ctypes.util
import grp
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from pipebotd.config.models import Operator, PipebotConfig, Recorder

ROOT = Path(__file__).resolve().parent.parent
UNIT = ROOT / "systemd" / "pipebotd.service"
RULES = ROOT / "systemd" / "99-pipebot.rules"
SYSUSERS = ROOT / "systemd" / "pipebotd.sysusers"
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed")


def unit_settings() -> dict[str, list[str]]:
    settings: dict[str, list[str]] = {}
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith(("#", "[")):
            continue
        key, _, value = line.partition("=")
        settings.setdefault(key, []).append(value)
    return settings


def test_the_unit_says_what_the_issue_asks() -> None:
    s = unit_settings()
    exec_start = "/opt/pipebotd/.venv/bin/pipebotd --config /etc/pipebotd/pipebotd.toml"
    assert s["ExecStart"] == [exec_start]
    assert s["Type"] == ["notify"]
    assert s["Restart"] == ["on-failure"]
    assert s["User"] == ["pipebot"] and s["SupplementaryGroups"] == ["dialout"]
    assert float(s["WatchdogSec"][0]) > 0
    assert s["ProtectSystem"] == ["strict"] and s["ProtectHome"] == ["yes"]
    assert s["NoNewPrivileges"] == ["yes"] and s["PrivateTmp"] == ["yes"]
    assert s["RestrictAddressFamilies"] == ["AF_UNIX AF_INET AF_INET6"]
    assert "PrivateDevices" not in s, "PrivateDevices=yes would hide the serial devices"
    assert {"char-ttyUSB rw", "char-ttyACM rw", "char-ttyAMA rw"} <= set(s["DeviceAllow"])
    assert s["StateDirectory"] == ["pipebotd pipebotd/recordings"]
    assert s["LogsDirectory"] == ["pipebotd"] and s["RuntimeDirectory"] == ["pipebotd"]


def test_a_sigterm_mid_inspection_retracts_within_the_stop_timeout() -> None:
    """systemd SIGKILLs after TimeoutStopSec: the retract's budget must fit in it, with the
    shutdown's own few seconds (PX4 hold 2 s, recorder close) to spare."""
    cfg = PipebotConfig.model_validate(
        tomllib.loads((ROOT / "config" / "pipebotd.toml").read_text())
    )
    stop_s = float(unit_settings()["TimeoutStopSec"][0])
    assert cfg.mission.stop_retract_s + 5.0 <= stop_s
    # A retract started just before the budget ends still has its retries and one move.
    assert cfg.mission.retract_retry_s < cfg.mission.stop_retract_s


def test_the_shipped_config_fits_the_unit_directories() -> None:
    cfg = PipebotConfig.model_validate(
        tomllib.loads((ROOT / "config" / "pipebotd.toml").read_text())
    )
    assert cfg.operator.socket.parent == Path("/run/pipebotd")  # RuntimeDirectory=
    assert cfg.recorder.directory.is_relative_to("/var/lib/pipebotd")  # StateDirectory=
    assert cfg.operator.group == "pipebot"
    assert Operator().socket.parent == Path("/run/pipebotd")
    assert Recorder().directory == Path("/var/lib/pipebotd/recordings")


def _verifiable_copy(tmp_path: Path) -> Path:
    """The unit with ExecStart pointing at a program this machine has (same arguments)."""
    text = UNIT.read_text()
    text, n = re.subn(
        r"^ExecStart=/opt/pipebotd/\.venv/bin/pipebotd ", "ExecStart=/bin/true ", text, flags=re.M
    )
    assert n == 1
    copy = tmp_path / "pipebotd.service"
    copy.write_text(text)
    return copy


@needs_analyze
def test_systemd_analyze_verify(tmp_path: Path) -> None:
    assert ANALYZE is not None
    copy = _verifiable_copy(tmp_path)
    proc = subprocess.run(
        [ANALYZE, "verify", "--recursive-errors=yes", str(copy)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "pipebotd.service" not in proc.stderr, proc.stderr


@needs_analyze
def test_systemd_analyze_verify_catches_a_broken_unit(tmp_path: Path) -> None:
    """The verify test can fail: a typo in a setting makes systemd-analyze complain."""
    assert ANALYZE is not None
    copy = _verifiable_copy(tmp_path)
    copy.write_text(copy.read_text().replace("Type=notify", "Type=notfy"))
    proc = subprocess.run(
        [ANALYZE, "verify", "--recursive-errors=yes", str(copy)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert "notfy" in proc.stderr


def exposure(path: Path) -> float:
    assert ANALYZE is not None
    proc = subprocess.run(
        [ANALYZE, "security", "--offline=true", "--no-pager", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", proc.stdout)
    assert m, proc.stdout + proc.stderr
    return float(m.group(1))


@needs_analyze
def test_systemd_analyze_security_score_at_most_4(tmp_path: Path) -> None:
    score = exposure(_verifiable_copy(tmp_path))
    assert score <= 4.0, f"exposure {score}"
    # and the score is the unit's doing: without the hardening it is far worse
    bare = tmp_path / "bare" / "pipebotd.service"
    bare.parent.mkdir()
    bare.write_text("[Service]\nType=notify\nExecStart=/bin/true\n")
    assert exposure(bare) > 8.0


@pytest.mark.skipif(shutil.which("systemd-sysusers") is None, reason="no systemd-sysusers")
def test_sysusers_creates_the_service_account(tmp_path: Path) -> None:
    (tmp_path / "etc").mkdir()
    (tmp_path / "etc" / "passwd").write_text("root:x:0:0:root:/root:/bin/bash\n")
    (tmp_path / "etc" / "group").write_text("root:x:0:\ndialout:x:20:\n")
    proc = subprocess.run(
        [
            "systemd-sysusers",
            "--dry-run",
            f"--root={tmp_path}",
            "--replace=/usr/lib/sysusers.d/pipebotd.conf",
            str(SYSUSERS),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout + proc.stderr
    assert "Creating group 'pipebot'" in out
    assert "Creating user 'pipebot'" in out


RULE = re.compile(r'\s*([A-Za-z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|=|:=)\s*"([^"]*)"\s*')


def parse_rule(line: str) -> list[tuple[str, str, str]]:
    parts = []
    for chunk in line.split('",'):
        chunk = chunk if chunk.endswith('"') else chunk + '"'
        m = RULE.fullmatch(chunk)
        assert m, f"cannot parse {chunk!r} in {line!r}"
        parts.append((m.group(1), m.group(2), m.group(3)))
    return parts


def test_udev_rules_give_each_device_a_stable_link() -> None:
    links = {}
    for line in RULES.read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        rule = parse_rule(line)
        keys = {k: (op, v) for k, op, v in rule}
        if "SYMLINK" in keys:
            assert keys["SYMLINK"][0] == "+="
            assert {"ATTRS{idVendor}", "ATTRS{idProduct}", "ATTRS{serial}"} <= set(keys)
            assert keys["ATTRS{serial}"][1].startswith("REPLACE_")  # documented placeholders
            assert re.fullmatch(r"[0-9a-f]{4}", keys["ATTRS{idVendor}"][1])
            assert keys["GROUP"] == ("=", "dialout") and keys["MODE"] == ("=", "0660")
            links[keys["SYMLINK"][1]] = keys["ATTRS{serial}"][1]
    assert {"pipebot-herkulex", "pipebot-microservo", "pipebot-base", "pipebot-autopilot"} <= set(
        links
    )
    text = RULES.read_text()
    for placeholder in links.values():
        assert text.count(placeholder) >= 2, f"{placeholder} is not documented in the header"


SECCOMP = ctypes.util.find_library("seccomp")


@pytest.mark.hil  # a whole dry-run
@needs_analyze
@pytest.mark.skipif(SECCOMP is None, reason="libseccomp is not installed")
def test_the_daemon_flies_under_the_units_own_syscall_filter(tmp_path: Path) -> None:
    """The whole compact mission, daemon and emulators, under the unit's SystemCallFilter.

    The operator socket's group is set (to this process's group, as the unit's Group= makes
    it on the robot), the case that once chowned the socket and died with EPERM at start.
    """
    group = grp.getgrgid(os.getegid()).gr_name
    dry = (ROOT / "config" / "dry-run.toml").read_text()
    cfg = tmp_path / "dry-run.toml"
    cfg.write_text(
        dry.replace(
            'scenario = "config/scenarios/paper-two-arrays.toml"',
            f'scenario = "{ROOT / "config" / "scenarios" / "compact-one-array.toml"}"',
        )
        .replace('socket = "recordings/operator.sock"', f'socket = "{tmp_path / "op.sock"}"')
        .replace('group = ""', f'group = "{group}"')
    )
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "tests" / "seccomp_exec.py"),
            str(UNIT),
            "--",
            sys.executable,
            "-m",
            "pipebotd.cli",
            "--dry-run",
            "--config",
            str(cfg),
            "--record-dir",
            str(tmp_path / "rec"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert "system calls allowed, the rest EPERM" in proc.stderr
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "mission SUCCESS" in proc.stdout, proc.stdout[-3000:]
    assert "PermissionError" not in proc.stderr


def test_the_filter_emulation_refuses_what_the_unit_forbids(tmp_path: Path) -> None:
    """The emulation is not a no-op: chown (``~@privileged``) fails under it, EPERM."""
    if ANALYZE is None or SECCOMP is None:
        pytest.skip("systemd-analyze or libseccomp is not installed")
    target = tmp_path / "f"
    target.write_text("")
    code = "import os, sys; os.chown(sys.argv[1], -1, os.getegid())"
    proc = subprocess.run(
        [
            *(sys.executable, str(ROOT / "tests" / "seccomp_exec.py"), str(UNIT), "--"),
            *(sys.executable, "-c", code, str(target)),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode != 0 and "PermissionError" in proc.stderr, proc.stderr
