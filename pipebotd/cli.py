"""``pipebotd``: the daemon, its dry-run, and its helpers.

pipebotd [--config FILE] [--record-dir DIR]     run on the robot
pipebotd --dry-run [...]                        the same against pipebot-hil's emulators
pipebotd check-config FILE...                   validate config and scenario files
pipebotd plan SCENARIO [...]                    plan a mission (see `pipebotd plan -h`)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pipebotd.config import ConfigError, PipebotConfig, Scenario
from pipebotd.config.loader import detect_kind, load_model, resolve_scenario_path
from pipebotd.mission.reach import unreachable_gaps
from pipebotd.recorder import RecorderError

DEFAULT_CONFIG = Path("/etc/pipebotd/pipebotd.toml")
DRY_RUN_CONFIG = Path("config/dry-run.toml")


def check_config(files: list[str]) -> int:
    if not files:
        print("usage: pipebotd check-config FILE...", file=sys.stderr)
        return 2
    bad = False
    for name in files:
        try:
            kind = detect_kind(name)
            model = load_model(name, kind)
            if isinstance(model, PipebotConfig):
                # A robot config is only as good as the scenario it names.
                scenario = resolve_scenario_path(model, Path(name))
                try:
                    site = load_model(scenario, Scenario)
                except ConfigError as exc:
                    raise ConfigError(
                        [f"{name}: mission.scenario: {line}" for line in exc.problems]
                    ) from None
                reach = unreachable_gaps(model, site)
                if reach:
                    raise ConfigError([f"{name}: mission.scenario: {line}" for line in reach])
        except ConfigError as exc:
            bad = True
            for line in exc.problems:
                print(line, file=sys.stderr)
            continue
        if isinstance(model, PipebotConfig):
            print(f"{name}: ok (robot config; scenario {scenario}: ok)")
        else:
            print(f"{name}: ok (scenario)")
    return 2 if bad else 0


def _plan(argv: list[str]) -> int:
    import importlib

    try:
        planning_cli = importlib.import_module("pipebotd.planning.cli")
    except ImportError as exc:
        print(f"pipebotd plan: planner unavailable: {exc}", file=sys.stderr)
        return 2
    rc: int = planning_cli.plan_cli(argv)
    return rc


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "check-config":
        return check_config(argv[1:])
    if argv and argv[0] == "plan":
        return _plan(argv[1:])

    p = argparse.ArgumentParser(
        prog="pipebotd", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help=f"robot config (default {DEFAULT_CONFIG}; {DRY_RUN_CONFIG} with --dry-run)",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="run against the emulators of pipebot-hil"
    )
    p.add_argument("--record-dir", type=Path, default=None, help="where the MCAP recording goes")
    p.add_argument(
        "--summary-json", type=Path, default=None, help="also write the run summary as JSON"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="dry-run: print every log line too")
    p.add_argument(
        "--gcs-port",
        type=int,
        default=None,
        help="dry-run: the emulated PX4 also sends MAVLink to this UDP port, for QGroundControl"
        " or MAVProxy (PX4 SITL uses 14550)",
    )
    p.add_argument("--duration", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    config_path: Path = args.config or (DRY_RUN_CONFIG if args.dry_run else DEFAULT_CONFIG)
    from pipebotd import log as logmod
    from pipebotd.app import RunOptions, run_daemon
    from pipebotd.config import load_config

    try:
        config = load_config(config_path)
        if args.dry_run and not args.verbose:
            # The console shows the mission's progress; warnings and errors come through
            # on stderr, everything is in the recording's `log` topic.
            logmod.configure(
                config.logging.level, "console", stream=sys.stderr, echo_level="warning"
            )
        else:
            logmod.configure(config.logging.level, config.logging.format)
        options = RunOptions(
            config_path=config_path,
            dry_run=args.dry_run,
            record_dir=args.record_dir,
            duration_s=args.duration,
            gcs_port=args.gcs_port,
        )
        result = run_daemon(config, options)
    except ConfigError as exc:
        for line in exc.problems:
            print(line, file=sys.stderr)
        return 2
    except RecorderError as exc:  # no mission without its recording
        print(f"pipebotd: {exc}", file=sys.stderr)
        return 2
    summary = {"exit_code": result.exit_code, "recording": str(result.recording), **result.summary}
    if args.summary_json:
        args.summary_json.write_text(json.dumps(summary, indent=2))
    print_summary(summary)
    return result.exit_code


def print_summary(summary: dict[str, object]) -> None:
    print("\n== pipebotd run summary ==")
    for key, value in summary.items():
        if key == "mission":  # printed in full by the mission job
            continue
        if key == "recording" and isinstance(value, list):
            value = ", ".join(str(v) for v in value)
        print(f"  {key}: {value}")


if __name__ == "__main__":
    sys.exit(main())
