"""The failsafe detector: plain function calls, no asyncio, no device."""

from __future__ import annotations

import dataclasses
import math

from pipebotd.config.scenario import NoFlyZone
from pipebotd.mission import task_manager as tm
from pipebotd.mission.failsafe import FailsafeDetector, Snapshot

S = 1_000_000_000  # ns per second


def detector(**kw: object) -> FailsafeDetector:
    args: dict[str, object] = {
        "low_battery_fraction": 0.25,
        "workspace_min_e": (0.0, 0.0, 0.0),
        "workspace_max_e": (10.0, 10.0, 5.0),
        "no_fly": [NoFlyZone(name="tower", min_e=[8.0, 8.0, 0.0], max_e=[9.0, 9.0, 5.0])],
    }
    args.update(kw)
    return FailsafeDetector(**args)  # type: ignore[arg-type]


def snap(**kw: object) -> Snapshot:
    """A healthy robot on the ground at (1, 1, 0) with a good fix, at t = 10 s."""
    base = Snapshot(
        now_ns=10 * S,
        connected_once=True,
        link_ok=True,
        armed=False,
        airborne=False,
        armed_sample_ns=9 * S,
        landed_sample_ns=9 * S,
        pilot_in_control=False,
        flight_mode="HOLD",
        fix_age_s=0.1,
        fix_quality="good",
        battery_fraction=0.9,
        position_e=(1.0, 1.0, 0.0),
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


def test_first_snapshot_reports_the_vehicle_and_nothing_else() -> None:
    d = detector()
    assert d.update(snap()) == [tm.VehicleReport(False, False)]
    assert d.update(snap()) == []  # unchanged facts are not reported again


def test_vehicle_report_on_every_change() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(armed=True)) == [tm.VehicleReport(True, False)]
    assert d.update(snap(armed=True, airborne=True)) == [tm.VehicleReport(True, True)]


def test_link_lost_once_and_only_after_the_first_connection() -> None:
    d = detector()
    assert d.update(snap(link_ok=False, connected_once=False)) == []
    assert d.update(snap(link_ok=False)) == [tm.LinkLost()]
    assert d.update(snap(link_ok=False)) == []


def test_link_restored_waits_for_telemetry_sent_after_it_returned() -> None:
    d = detector()
    d.update(snap())
    d.update(snap(link_ok=False, now_ns=11 * S))
    # Back at 12 s, but the armed and landed samples are older: not reported yet.
    assert d.update(snap(now_ns=12 * S)) == []
    assert d.update(snap(now_ns=13 * S, armed_sample_ns=int(12.5 * S))) == []
    fresh = snap(now_ns=int(13.5 * S), armed=True, armed_sample_ns=13 * S, landed_sample_ns=13 * S)
    assert d.update(fresh) == [tm.LinkRestored(True, False)]
    assert d.update(fresh) == []  # the restore reported these facts already


def test_link_restored_with_stale_facts_after_the_grace_period() -> None:
    d = detector()
    d.update(snap())
    d.update(snap(link_ok=False, now_ns=11 * S))
    assert d.update(snap(now_ns=12 * S)) == []
    assert d.update(snap(now_ns=14 * S)) == []  # 2.0 s: not past it yet
    assert d.update(snap(now_ns=14 * S + 1)) == [tm.LinkRestored(False, False)]


def test_pilot_takeover_on_its_edge() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(pilot_in_control=True, flight_mode="POSCTL")) == [
        tm.PilotTakeover("flight mode POSCTL")
    ]
    assert d.update(snap(pilot_in_control=True)) == []
    assert d.update(snap()) == []
    assert d.update(snap(pilot_in_control=True, flight_mode="MANUAL")) == [
        tm.PilotTakeover("flight mode MANUAL")
    ]


def test_fix_lost_only_after_a_good_fix_and_restored_once() -> None:
    d = detector()
    assert d.update(snap(fix_age_s=math.inf, fix_quality=None)) == [tm.VehicleReport(False, False)]
    assert d.update(snap(fix_age_s=math.inf, fix_quality=None)) == []  # never had one
    d.update(snap())
    assert d.update(snap(fix_age_s=1.0, fix_quality="good")) == []  # 1.0 s is still good
    assert d.update(snap(fix_age_s=1.5, fix_quality="degraded")) == [
        tm.FixLost("last good fix 1.5 s ago (quality degraded)")
    ]
    assert d.update(snap(fix_age_s=3.0, fix_quality="degraded")) == []
    assert d.update(snap()) == [tm.FixRestored()]
    assert d.update(snap()) == []


def test_fix_lost_names_no_quality_without_a_fix() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(fix_age_s=math.inf, fix_quality=None)) == [
        tm.FixLost("last good fix inf s ago (quality none)")
    ]


def test_low_battery_once_below_the_threshold_and_never_on_nan() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(battery_fraction=math.nan)) == []
    assert d.update(snap(battery_fraction=0.25)) == []  # at the threshold is not below it
    assert d.update(snap(battery_fraction=0.2)) == [tm.LowBattery(0.2)]
    assert d.update(snap(battery_fraction=0.1)) == []


def test_geofence_outside_the_workspace_past_the_margin() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(position_e=(10.4, 5.0, 1.0))) == []  # within the 0.5 m margin
    assert d.update(snap(position_e=(10.6, 5.0, 1.0))) == [
        tm.GeofenceBreach("at (10.60, 5.00, 1.00) m, outside the workspace")
    ]
    assert d.update(snap(position_e=(11.0, 5.0, 1.0))) == []  # raised once per run


def test_geofence_inside_a_no_fly_zone() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(position_e=None)) == []
    assert d.update(snap(position_e=(8.5, 8.5, 2.0))) == [
        tm.GeofenceBreach("at (8.50, 8.50, 2.00) m, inside no-fly zone tower")
    ]


def test_steering_fault_only_while_rolling_and_every_period() -> None:
    d = detector()
    d.update(snap())
    assert d.update(snap(steering_fault=True, steering_status_error=0x24)) == []
    expected = [tm.ServoFault("steering", "DRS-0402 status 0x24")]
    rolling = snap(steering_fault=True, steering_status_error=0x24, rolling=True)
    assert d.update(rolling) == expected
    assert d.update(rolling) == expected


def test_events_of_one_period_in_the_machines_order() -> None:
    d = detector()
    d.update(snap())
    out = d.update(
        snap(
            link_ok=False,
            armed=True,
            pilot_in_control=True,
            flight_mode="MANUAL",
            fix_age_s=5.0,
            fix_quality="lost",
            battery_fraction=0.1,
            position_e=(20.0, 0.0, 0.0),
            rolling=True,
            steering_fault=True,
        )
    )
    assert [type(e) for e in out] == [
        tm.LinkLost,
        tm.PilotTakeover,
        tm.FixLost,
        tm.LowBattery,
        tm.GeofenceBreach,
        tm.ServoFault,
    ]
