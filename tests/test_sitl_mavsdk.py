"""MAVSDK 4.x (the native ctypes API, ``mavsdk==4.1.0``) as an independent client of the SITL:
it must discover the vehicle as an ArduPilot rover, stream its position and arm it."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import pytest

from sitl.testing import SitlProcess

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")


async def _session(url: str) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    out: dict = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK found no autopilot"
        tel = TelemetryAsync(system)
        async def first_fix():
            async for pos in tel.subscribe_position():
                if pos.latitude_deg != 0.0:
                    return pos
        pos = await asyncio.wait_for(first_fix(), 20.0)
        out["lat"], out["lon"] = pos.latitude_deg, pos.longitude_deg
        async def armable():
            async for h in tel.subscribe_health():
                if h.is_armable and h.is_global_position_ok:
                    return h
        await asyncio.wait_for(armable(), 20.0)
        await ActionAsync(system).arm()
        async def armed():
            async for a in tel.subscribe_armed():
                if a:
                    return a
        out["armed"] = await asyncio.wait_for(armed(), 10.0)
        async def mode():
            async for fm in tel.subscribe_flight_mode():
                return fm
        out["mode"] = await asyncio.wait_for(mode(), 10.0)
    return out


@pytest.mark.timeout(90)
def test_mavsdk_connects_reads_position_and_arms(start_sitl: Callable[[list[str]], SitlProcess]) -> None:
    sitl = start_sitl(["--vehicle", "turtlebot", "--scenario", "rover-s1", "--speedup", "2"])
    res = asyncio.run(_session(f"tcpout://127.0.0.1:{sitl.port}"))
    assert res["armed"] is True
    assert abs(res["lat"] - 40.11) < 1e-3 and abs(res["lon"] + 88.227) < 1e-3
