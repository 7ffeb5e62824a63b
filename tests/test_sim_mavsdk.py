"""MAVSDK 4.1 (the real native library) accepts the simulator as a PX4 autopilot and flies it.

Real UDP on 127.0.0.1; the mission is the docs/ARCHITECTURE.md layout built by hand with
MissionRaw's MissionItem.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.camera import CameraAsync
from mavsdk.asyncio.plugins.gimbal import GimbalAsync
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from avr_mission.geo import LocalFrame, Origin
from tests.test_sim_support import HOME, VIEWS, free_udp_port, layout_mission, make_vehicle

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def raw_items() -> list[MissionItem]:
    return [
        MissionItem(
            i,
            it.frame,
            it.command,
            1 if i == 0 else 0,
            1,
            it.p1,
            it.p2,
            it.p3,
            it.p4,
            it.x,
            it.y,
            it.z,
            0,
        )
        for i, it in enumerate(layout_mission(VIEWS))
    ]


async def fly_with_mavsdk(port: int, sim) -> dict:
    out: dict = {"captures": [], "gimbal": [], "progress": []}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=10)
        assert system is not None, "MAVSDK found no autopilot"
        tel, action = TelemetryAsync(system), ActionAsync(system)
        mission, camera, gimbal = MissionRawAsync(system), CameraAsync(system), GimbalAsync(system)

        async def health() -> None:
            async for ok in tel.subscribe_health_all_ok():
                if ok:
                    return

        await asyncio.wait_for(health(), timeout=20)
        out["health_t_s"] = sim.t_s

        async def captures() -> None:
            async for info in camera.subscribe_capture_info():
                out["captures"].append((time.monotonic(), info))

        async def attitude() -> None:
            async for att in gimbal.subscribe_attitude():
                out["gimbal"].append((time.monotonic(), att.euler_angle_forward.pitch_deg))

        tasks = [asyncio.create_task(captures()), asyncio.create_task(attitude())]
        items = raw_items()
        await mission.upload_mission(items)
        out["download"] = await mission.download_mission()
        await action.arm()
        await mission.start_mission()

        async def progress() -> None:
            async for p in mission.subscribe_mission_progress():
                out["progress"].append((p.current, p.total))
                if p.current >= p.total - 1:
                    return

        await asyncio.wait_for(progress(), timeout=60)

        async def disarmed() -> None:
            async for armed in tel.subscribe_armed():
                if not armed:
                    return

        await asyncio.wait_for(disarmed(), timeout=60)
        out["mode"] = await tel.flight_mode()
        await asyncio.sleep(0.3)
        for task in tasks:
            task.cancel()
    return out


def test_mavsdk_uploads_flies_photographs_and_returns():
    port = free_udp_port()
    with make_vehicle(port, speed=20, ekf_ready_s=20.0, trigger_latency_s=0.0) as sim:
        out = asyncio.run(fly_with_mavsdk(port, sim))
    assert out["health_t_s"] >= 20.0  # health came with the estimator, not before
    items = layout_mission(VIEWS)
    down = out["download"]
    assert [d.command for d in down] == [it.command for it in items]
    assert [d.frame for d in down] == [6 if it.frame == 3 else it.frame for it in items]
    assert [(d.x, d.y) for d in down] == [(it.x, it.y) for it in items]
    assert out["progress"][-1] == (len(items) - 1, len(items))
    frame = LocalFrame(Origin(*HOME))
    home_amsl_m = next(alt for _, why, alt in sim.nav.home_updates if why == "take-off")
    autopilot = [(t, c) for t, c in out["captures"] if c.component_id == 1]
    camera = [c for _, c in out["captures"] if c.component_id == 100]
    assert [c.index for _, c in autopilot] == [0, 1, 2] == [c.index for c in camera]
    assert all(c.is_success for _, c in autopilot)
    for (t_wall, cap), view in zip(autopilot, VIEWS, strict=True):
        p = cap.position
        enu = frame.latlon_amsl_to_enu([(p.latitude_deg, p.longitude_deg, p.absolute_altitude_m)])[
            0
        ]
        # Relative-altitude items fly against the home PX4 set at take-off from its noisy GPS
        # altitude (0.5 m std), so the height is judged against that home, not the true one.
        # The autopilot's relative_alt is its distance to the ground (flat at the boot home),
        # as PX4 v1.15 sends it: the height plus the take-off home's offset from that ground
        # (-0.97 m in a run that judged it against the bare height and failed at 8.86 m).
        assert math.dist(enu[:2], view.enu_m[:2]) < 1.0
        ground_offset_m = home_amsl_m - HOME[2]
        assert p.relative_altitude_m == pytest.approx(view.enu_m[2] + ground_offset_m, abs=1.0)
        assert p.absolute_altitude_m - home_amsl_m == pytest.approx(view.enu_m[2], abs=1.0)
        assert cap.attitude_euler_angle.pitch_deg == pytest.approx(view.pitch_deg, abs=2.0)
        before = [pitch for t, pitch in out["gimbal"] if t <= t_wall]
        assert before and abs(before[-1] - view.pitch_deg) < 2.0  # gimbal attitude at photo
    assert out["mode"].name == "HOLD"  # back to Hold after the auto-disarm
    assert sim.landed_state == 1 and math.dist(sim.position_enu_m, (0, 0, 0)) < 2.5
