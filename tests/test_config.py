"""Bad configuration: one clear line per problem, naming file, field (and line), exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from pipebotd.app import RunOptions, run_daemon
from pipebotd.cli import main as pipebotd_main
from pipebotd.config import ConfigError, load_config, load_scenario

ROOT = Path(__file__).resolve().parent.parent
DRY = (ROOT / "config" / "dry-run.toml").read_text()
ROBOT = (ROOT / "config" / "pipebotd.toml").read_text()
SCENARIO = (ROOT / "config" / "scenarios" / "paper-two-arrays.toml").read_text()


def test_shipped_files_are_valid() -> None:
    load_config(ROOT / "config" / "pipebotd.toml")
    cfg = load_config(ROOT / "config" / "dry-run.toml")
    assert cfg.herkulex.port.url == "hil:herkulex"
    sc = load_scenario(ROOT / "config" / "scenarios" / "paper-two-arrays.toml")
    assert [a.n_pipes for a in sc.arrays] == [3, 3]
    assert sc.gamma() == [[1, 0], [0, 1]]
    assert sc.planner.delta_m == 0.5 and sc.planner.beta_deg == 15.0


# (name, file text, expected fragments of the single problem line)
CASES = [
    ("wrong type", DRY.replace("baud = 115200", 'baud = "fast"', 1), ["herkulex.port.baud", ":6:"]),
    (
        "unknown key",
        DRY.replace('directory = "recordings"', 'directory = "recordings"\nflush_every = 3'),
        ["recorder.flush_every", "unknown key"],
    ),
    (
        "missing key",
        DRY.replace('[herkulex.port]\nurl = "hil:herkulex"\n', "[herkulex.port]\n"),
        ["herkulex.port.url", "required key is missing"],
    ),
    (
        "missing section",
        DRY.replace('[microservo.port]\nurl = "hil:microservo"\nbaud = 115200\n', ""),
        ["bad.toml: microservo: required key is missing"],
    ),
    (
        "bad toml syntax",
        DRY.replace("baud = 115200", "baud = = 115200", 1),
        [":6:", "TOML syntax error"],
    ),
    (
        "negative rate",
        DRY.replace("poll_hz = 10.0", "poll_hz = -5.0"),
        ["total_station.poll_hz", "greater than 0"],
    ),
    (
        "rate too high",
        DRY.replace("poll_hz = 10.0", "poll_hz = 500.0"),
        ["total_station.poll_hz", "less than or equal to 50"],
    ),
    (
        "out-of-range angle",
        DRY + "\n[robot]\nsteering_max_deg = 90\n",
        ["robot.steering_max_deg", "less than or equal to 45"],
    ),
    ("unsupported baud", DRY.replace("baud = 115200", "baud = 115201", 1), ["herkulex.port.baud"]),
    (
        "flush interval over a second",
        DRY.replace('directory = "recordings"', 'directory = "recordings"\nflush_interval_s = 5'),
        ["recorder.flush_interval_s"],
    ),
    (
        "setpoint rate below 20 Hz",
        DRY.replace("takeoff_altitude_m = 2.0", "setpoint_rate_hz = 5"),
        ["autopilot.setpoint_rate_hz", "greater than or equal to 20"],
    ),
    # Strict: no coercion of strings, and every number finite.
    (
        "a string for a boolean",
        DRY.replace("autostart = true", 'autostart = "yes"'),
        ["mission.autostart", "valid boolean", ":30:"],
    ),
    (
        "a string for a number",
        DRY.replace("poll_hz = 10.0", 'poll_hz = "10"'),
        ["total_station.poll_hz", "valid number"],
    ),
    (
        "an infinite timeout",
        DRY.replace("autostart = true", "autostart = true\nlink_lost_timeout_s = inf"),
        ["mission.link_lost_timeout_s", "finite number"],
    ),
    (
        "a NaN gain",
        DRY + "\n[base_control]\nkp = nan\n",
        ["base_control.kp", "finite number"],
    ),
    (
        "an operator socket path longer than sun_path",
        DRY.replace('socket = "recordings/operator.sock"', f'socket = "/tmp/{"s" * 120}.sock"'),
        ["operator.socket", "at most 107 fit", ":36:"],
    ),
    (
        "a robot config naming a scenario that does not exist",
        DRY.replace("paper-two-arrays.toml", "no-such-site.toml"),
        ["mission.scenario", "no-such-site.toml: file not found"],
    ),
]


@pytest.mark.parametrize(("name", "text", "fragments"), CASES, ids=[c[0] for c in CASES])
def test_bad_config_gives_one_clear_line(
    tmp_path: Path, name: str, text: str, fragments: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    assert pipebotd_main(["check-config", str(f)]) == 2
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    line = out.err.strip()
    assert "\n" not in line and line.startswith(str(f)), line
    for frag in fragments:
        assert frag in line, (frag, line)


def test_a_gap_beyond_the_guide_s_reach_is_refused_before_anything_flies(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Gap 2 of a four-pipe rack is 0.30 m across: the guide reaches ±0.28 m. The yard
    dry-run found it with the robot on the rack; check-config and the daemon say it first."""
    site = (ROOT / "config" / "scenarios" / "yard-four-racks.toml").read_text()
    i = site.index('name = "IP-C"')
    j = site.index("gap = 1", i)
    site = site[:j] + "gap = 2" + site[j + len("gap = 1") :]
    (tmp_path / "site.toml").write_text(site)
    cfg = tmp_path / "robot.toml"
    cfg.write_text(
        DRY.replace("config/scenarios/paper-two-arrays.toml", str(tmp_path / "site.toml"))
    )
    assert pipebotd_main(["check-config", str(cfg)]) == 2
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and "'IP-C': gap 2 of 'rack-C' is +0.300 m along the guide" in line
    with pytest.raises(ConfigError, match="IP-C"):
        run_daemon(load_config(cfg), RunOptions(config_path=cfg, dry_run=True, record_dir=tmp_path))


def test_missing_file(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert pipebotd_main(["check-config", str(tmp_path / "nope.toml")]) == 2
    assert capsys.readouterr().err.strip() == f"{tmp_path / 'nope.toml'}: file not found"


SCENARIO_CASES = [
    (
        "asymmetric gamma",
        SCENARIO.replace("connection = [[1, 0], [0, 1]]", "connection = [[1, 1], [0, 1]]"),
        "not symmetric",
    ),
    (
        "gamma wrong size",
        SCENARIO.replace("connection = [[1, 0], [0, 1]]", "connection = [[1]]"),
        "2×2",
    ),
    (
        "point outside workspace",
        SCENARIO.replace("position_e = [4.5, 4.0, 1.5]", "position_e = [40.5, 4.0, 1.5]"),
        "outside the workspace",
    ),
    (
        "point on unknown array",
        SCENARIO.replace('array = "array-1"', 'array = "array-9"'),
        "unknown array",
    ),
    (
        "pipes too thick for the base",
        SCENARIO.replace("pipe_diameter_m = 0.2", "pipe_diameter_m = 0.5", 1),
        "arrays.0.pipe_diameter_m",
    ),
    (
        "defect on a pipe that does not exist",
        SCENARIO.replace("pipe = 1", "pipe = 7"),
        "has 3 pipes",
    ),
    (
        "infinite workspace",
        SCENARIO.replace(
            "workspace_max_e = [10.0, 10.0, 5.0]", "workspace_max_e = [inf, 10.0, 5.0]"
        ),
        "workspace_max_e.0: Input should be a finite number",
    ),
    (
        "a no-fly box with a NaN corner",
        SCENARIO + '\n[[no_fly]]\nname = "n"\nmin_e = [nan, 0.0, 0.0]\nmax_e = [1.0, 1.0, 1.0]\n',
        "no_fly.0.min_e.0: Input should be a finite number",
    ),
]


@pytest.mark.parametrize(
    ("name", "text", "fragment"), SCENARIO_CASES, ids=[c[0] for c in SCENARIO_CASES]
)
def test_bad_scenario(tmp_path: Path, name: str, text: str, fragment: str) -> None:
    f = tmp_path / "scenario.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_scenario(f)
    assert len(err.value.problems) == 1, err.value.problems
    assert fragment in err.value.problems[0] and err.value.problems[0].startswith(str(f))


def test_serial_port_that_does_not_exist_stops_the_daemon(tmp_path: Path) -> None:
    f = tmp_path / "robot.toml"
    f.write_text(
        ROBOT.replace(
            "/etc/pipebotd/scenarios/paper-two-arrays.toml",
            str(ROOT / "config" / "scenarios" / "paper-two-arrays.toml"),
        )
    )
    cfg = load_config(f)
    with pytest.raises(ConfigError) as err:
        run_daemon(cfg, RunOptions(config_path=f, record_dir=tmp_path))
    problems = err.value.problems
    assert len(problems) == 3  # herkulex, microservo, rolling base; the total station is a socket
    assert all("does not exist" in p and p.startswith(str(f)) for p in problems)
    assert "herkulex.port.url" in problems[0]


def test_cli_exit_status_and_no_traceback(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(
        DRY.replace('directory = "recordings"', 'directory = "recordings"\nflush_every = 3')
    )
    proc = subprocess.run(
        [sys.executable, "-m", "pipebotd.cli", "--dry-run", "--config", str(f)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith(
        "recorder.flush_every: unknown key (not a setting of this section)"
    )


@pytest.mark.parametrize("kind", ["a file", "under /proc"])
def test_unusable_record_dir_is_one_line_and_exit_2(tmp_path: Path, kind: str) -> None:
    if kind == "a file":
        target = tmp_path / "recordings"
        target.write_text("not a directory")
        expect = "recording directory is not a directory"
    else:
        target = Path("/proc/pipebotd-recordings")
        expect = "cannot create the recording directory"
    cfg = ROOT / "config" / "dry-run.toml"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipebotd.cli",
            "--dry-run",
            "--config",
            str(cfg),
            "--record-dir",
            str(target),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    err = proc.stderr.strip()
    assert proc.returncode == 2
    assert "Traceback" not in err and "\n" not in err
    assert err.startswith(f"{target}: {expect}"), err
