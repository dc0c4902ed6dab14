"""The emulated PX4's parameters as pymavlink and MAVSDK's param plugin see them.

PX4 keeps INT32 and FLOAT parameters; PARAM_VALUE carries an INT32 bytewise, and a
PARAM_SET of the wrong type is refused without an answer.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import pytest
from autopilot_rig import emulated_px4, physics
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.plugins.param import ParamError
from pymavlink.dialects.v20 import common as mavlink

from drivers.autopilot.emulator import Guidance, Px4Emulator, int32_as_param_float
from drivers.autopilot.emulator.params import PARAM_SPECS, coerce_param, param_float_as_int32
from pipebotd.config.scenario import Scenario
from pipebotd.hil.multirotor import Hexarotor
from pipebotd.hil.world import World

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32

pytestmark = pytest.mark.hil


def test_px4_types_of_the_parameters_the_daemon_and_its_tools_read() -> None:
    int32 = {"NAV_DLL_ACT", "COM_DL_LOSS_T", "COM_OBL_RC_ACT", "GF_ACTION", "EKF2_EV_CTRL"}
    real32 = {"COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST"}
    for name in int32 | {"EKF2_HGT_REF"}:
        assert PARAM_SPECS[name].param_type == INT32, name
    for name in real32 | {"COM_FAIL_ACT_T", "COM_DISARM_LAND"}:
        assert PARAM_SPECS[name].param_type == REAL32, name
    assert "COM_OBL_HOLD_T" not in PARAM_SPECS  # not a PX4 parameter
    assert param_float_as_int32(int32_as_param_float(-1)) == -1
    assert param_float_as_int32(int32_as_param_float(2**31 - 1)) == 2**31 - 1
    assert coerce_param("NAV_DLL_ACT", 3.0) == 3 and isinstance(coerce_param("NAV_DLL_ACT", 3), int)
    with pytest.raises(ValueError):
        coerce_param("NAV_DLL_ACT", 1.5)
    with pytest.raises(KeyError):
        coerce_param("COM_OBL_HOLD_T", 3.0)


async def test_pymavlink_reads_typed_values_and_a_wrong_type_set_is_refused(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with emulated_px4(paper_scenario, udp_port) as (px4, _world, gcs):
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NAV_DLL_ACT", -1))
        value = await gcs.next("PARAM_VALUE")
        assert value.param_id == "NAV_DLL_ACT" and value.param_type == INT32
        assert param_float_as_int32(value.param_value) == 2
        assert value.param_count == len(PARAM_SPECS)

        n = len(gcs.by_type["PARAM_VALUE"])
        gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_DL_LOSS_T", int32_as_param_float(5), INT32))
        value = await gcs.next("PARAM_VALUE", after=n)
        assert value.param_id == "COM_DL_LOSS_T" and value.param_type == INT32
        assert param_float_as_int32(value.param_value) == 5 and px4.params["COM_DL_LOSS_T"] == 5

        # A REAL32 set of an INT32 parameter gets no answer and changes nothing: the next
        # PARAM_VALUE is the one a following read asks for, with the value unchanged.
        n = len(gcs.by_type["PARAM_VALUE"])
        gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_DL_LOSS_T", 7.0, REAL32))
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_DL_LOSS_T", -1))
        value = await gcs.next("PARAM_VALUE", after=n)
        assert param_float_as_int32(value.param_value) == 5 and px4.params["COM_DL_LOSS_T"] == 5
        assert px4.param_server.refused_sets == {"type_mismatch": 1}

        # Addressed to another system: ignored. A listing gives every parameter, typed.
        n = len(gcs.by_type["PARAM_VALUE"])
        gcs.send(gcs.mav.param_request_list_encode(42, 1))
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        await gcs.next("PARAM_VALUE", after=n + len(PARAM_SPECS) - 1)
        listed = gcs.by_type["PARAM_VALUE"][n:]
        assert len(listed) == len(PARAM_SPECS)
        assert {v.param_id: v.param_type for v in listed} == {
            name: spec.param_type for name, spec in PARAM_SPECS.items()
        }
        assert sorted(v.param_index for v in listed) == list(range(len(PARAM_SPECS)))


@contextlib.asynccontextmanager
async def mavsdk_on_emulator(
    scenario: Scenario, port: int
) -> AsyncIterator[tuple[Px4Emulator, Any]]:
    world = World(scenario)
    guidance = Guidance()
    airframe = Hexarotor(world, guidance)
    world.add(airframe)
    px4 = Px4Emulator(("127.0.0.1", port), airframe, guidance, heartbeat_hz=5.0)
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(px4.run()), tg.create_task(physics(world))]
            try:
                await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
                system = await mavsdk.first_autopilot(timeout_s=5.0)
                assert system is not None
                yield px4, system
            finally:
                for t in tasks:
                    t.cancel()
    finally:
        mavsdk.destroy()


async def test_mavsdk_param_plugin_gets_and_sets_ints_and_floats(
    paper_scenario: Scenario, udp_port: int
) -> None:
    async with mavsdk_on_emulator(paper_scenario, udp_port) as (px4, system):
        param = ParamAsync(system)
        try:
            assert await param.get_param_int("NAV_DLL_ACT") == 2
            assert await param.get_param_int("EKF2_EV_CTRL") == 3
            assert await param.get_param_float("COM_OF_LOSS_T") == pytest.approx(1.0)
            await param.set_param_int("COM_DL_LOSS_T", 6)
            assert px4.params["COM_DL_LOSS_T"] == 6
            assert await param.get_param_int("COM_DL_LOSS_T") == 6
            await param.set_param_float("MIS_TAKEOFF_ALT", 1.75)
            assert px4.params["MIS_TAKEOFF_ALT"] == pytest.approx(1.75)
            with pytest.raises(ParamError, match="WRONG_TYPE"):
                await param.get_param_float("NAV_DLL_ACT")
        finally:
            param.destroy()
