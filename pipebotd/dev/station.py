"""Total-station bring-up: what the instrument is, how it is set up, one measured point.

Through :class:`drivers.leica.client.TotalStationClient`: its session does what it does in
the daemon (COM_NullProc, the instrument's name, serial and versions, tracking EDM, ATR and
LOCK, fine-adjust, lock-in, continuous distance); once it tracks, the battery
(CSV_CheckPower), the prism (BAP_GetPrismType, TMC_GetPrismCorr), the station set-up
(TMC_GetStation) and one TMC_GetCoordinate are asked for.
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.leica.client import GeoComError, InstrumentInfo, TotalStationClient, TotalStationFix
from drivers.leica.codec import Rpc

PRISM_TYPES = {
    0: "ROUND",
    1: "MINI",
    2: "TAPE",
    3: "360",
    4: "USER1",
    5: "USER2",
    6: "USER3",
    7: "MINI360",
    8: "MINI_ZERO",
    9: "USER",
    10: "NDS_TAPE",
    11: "GRZ121",
    12: "MA_MPR122",
}
"""GeoCOM BAP_PRISMTYPE."""

POWER_SOURCES = {0: "internal battery", 1: "external", 2: "external"}


@dataclass(frozen=True)
class StationInfo:
    instrument: InstrumentInfo
    battery_percent: int
    power_source: int
    prism_type: int
    prism_constant_m: float
    station_enh_m: tuple[float, float, float]
    instrument_height_m: float
    fix: TotalStationFix

    @property
    def prism_name(self) -> str:
        return PRISM_TYPES.get(self.prism_type, f"type {self.prism_type}")


async def read_info(client: TotalStationClient) -> StationInfo:
    """After ``wait_tracking``: the instrument's state and one coordinate."""
    assert client.info is not None  # the session's set-up read it before tracking
    power = await client.request(Rpc.CSV_CheckPower, retries=client.retries)
    if power.com_rc or power.rc:
        raise GeoComError(Rpc.CSV_CheckPower, power)
    prism = await client.request(Rpc.BAP_GetPrismType, retries=client.retries)
    corr = await client.request(Rpc.TMC_GetPrismCorr, retries=client.retries)
    station = await client.request(Rpc.TMC_GetStation, retries=client.retries)
    for rpc, reply in (
        (Rpc.BAP_GetPrismType, prism),
        (Rpc.TMC_GetPrismCorr, corr),
        (Rpc.TMC_GetStation, station),
    ):
        if reply.com_rc or reply.rc:
            raise GeoComError(rpc, reply)
    fix = await client.get_coordinate()
    e0, n0, h0, hi = station.floats(4)
    return StationInfo(
        instrument=client.info,
        battery_percent=power.integer(0),
        power_source=power.integer(1),
        prism_type=prism.integer(0),
        prism_constant_m=corr.number(0),
        station_enh_m=(e0, n0, h0),
        instrument_height_m=hi,
        fix=fix,
    )


def format_info(url: str, s: StationInfo) -> list[str]:
    i = s.instrument
    p = s.fix.prism_e
    return [
        f"instrument  {i.name} on {url}",
        f"serial      {i.serial_number}",
        f"firmware    {'.'.join(map(str, i.firmware_version))} "
        f"(GeoCOM {'.'.join(map(str, i.geocom_version))})",
        f"battery     {s.battery_percent} % "
        f"({POWER_SOURCES.get(s.power_source, f'source {s.power_source}')})",
        f"prism       {s.prism_name}, constant {s.prism_constant_m * 1000:+.1f} mm",
        f"station     E {s.station_enh_m[0]:.3f}  N {s.station_enh_m[1]:.3f}  "
        f"H {s.station_enh_m[2]:.3f} m, instrument height {s.instrument_height_m:.3f} m",
        f"coordinate  E {p[0]:.4f}  N {p[1]:.4f}  H {p[2]:.4f} m  "
        f"({s.fix.quality}, {s.fix.rc_name})",
    ]
