"""Autopilot bring-up: PX4's version (AUTOPILOT_VERSION) and the parameters preflight checks."""

from __future__ import annotations

from drivers.autopilot.param_reader import AutopilotVersion, MavlinkParams
from pipebotd.preflight import PX4_EXPECTED, Check, param_checks


async def read_info(
    link: MavlinkParams, heartbeat_timeout_s: float
) -> tuple[AutopilotVersion, list[Check]]:
    await link.wait_heartbeat(heartbeat_timeout_s)
    version = await link.version()
    params = await link.read(rule.name for rule in PX4_EXPECTED)
    return version, param_checks(params)


def format_info(url: str, version: AutopilotVersion, checks: list[Check]) -> list[str]:
    lines = [
        f"autopilot   {version} on {url}, system {version.system_id}",
        f"board       vendor 0x{version.vendor_id:04X} product 0x{version.product_id:04X}",
        f"{'parameter':<20} {'value':>10}  {'expected':<16} result",
    ]
    why = {f"px4:{r.name}": r.why for r in PX4_EXPECTED}
    for c in checks:
        name = c.name.removeprefix("px4:")
        lines.append(f"{name:<20} {c.value:>10}  {c.expected:<16} {c.verdict}  ({why[c.name]})")
    return lines
