"""Interop with MAVSDK (the Dronecode SDK; its C++ core ships in the ``mavsdk`` wheel): a ground
station nobody here wrote discovers a simhost vehicle as an autopilot of the right kind, reads its
position, flight mode and readiness, arms it and takes it off -- for both profiles."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import mavsdk  # a test dependency: missing, this fails rather than skips
import pytest
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry
from support import serving, wait_for

from simhost.cli import SimhostConfig, build_host
from simhost.host import SimHost

HOME_LAT, HOME_LON = 47.397742, 8.545594


@contextmanager
def vehicle(profile: str) -> Iterator[SimHost]:
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=(0,), profiles=(profile,), start_ned_m=((0.0, 0.0, 0.0),), base_port=0, prearm_delay_s=1.0
    )
    with serving(build_host(cfg)) as host:
        yield host


@pytest.mark.parametrize(
    ("profile", "autopilot", "first_mode"),
    [
        ("ardupilot", mavsdk.Autopilot.ARDUPILOT, FlightMode.STABILIZED),
        ("px4", mavsdk.Autopilot.PX4, FlightMode.HOLD),
    ],
)
def test_mavsdk_discovers_reads_arms_and_takes_off_a_simhost_vehicle(
    profile: str, autopilot, first_mode
) -> None:  # noqa: ANN001
    mavsdk.log_subscribe(lambda level, message, file, line: True)  # keep the test's output quiet
    with vehicle(profile) as host:
        gcs = mavsdk.Mavsdk(
            mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        )
        try:
            assert (
                gcs.add_any_connection(f"udpout://127.0.0.1:{host.ports[0]}")
                == mavsdk.ConnectionResult.SUCCESS
            )
            system = gcs.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            assert system.get_system_id() == 1 and system.is_connected()
            assert system.autopilot_type() == autopilot
            assert system.vehicle_type() == mavsdk.Vehicle.MULTICOPTER
            telemetry, action = Telemetry(system), Action(system)
            modes: list[FlightMode] = []
            telemetry.subscribe_flight_mode(lambda mode, *_: modes.append(mode))
            assert wait_for(lambda: first_mode in modes, 5.0), modes
            position = telemetry.position()
            assert position.latitude_deg == pytest.approx(HOME_LAT, abs=1e-4)
            assert position.longitude_deg == pytest.approx(HOME_LON, abs=1e-4)
            assert wait_for(lambda: telemetry.health().is_armable, 5.0), telemetry.health()
            action.arm()  # raises ActionError if the vehicle refuses
            assert wait_for(lambda: telemetry.armed(), 3.0)
            action.takeoff()
            assert wait_for(lambda: telemetry.position().relative_altitude_m > 1.5, 10.0), (
                telemetry.position()
            )
            assert -host.fleet.pos_ned_m[0, 2] > 1.5  # the vehicle itself climbed, not only its report
        finally:
            gcs.destroy()


def test_mavsdk_offboard_flies_velocity_ned_yaw_on_a_px4_vehicle() -> None:
    """MAVSDK's own parameter and offboard paths: PX4 parameters read and set, VelocityNedYaw
    (type_mask 0x09C7), offboard.start(), and the vehicle's reported velocity and heading follow."""
    from mavsdk.plugins.offboard.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.param.param import Param

    mavsdk.log_subscribe(lambda level, message, file, line: True)
    with vehicle("px4") as host:
        gcs = mavsdk.Mavsdk(
            mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        )
        try:
            assert (
                gcs.add_any_connection(f"udpout://127.0.0.1:{host.ports[0]}")
                == mavsdk.ConnectionResult.SUCCESS
            )
            system = gcs.first_autopilot(10.0)
            assert system is not None, "MAVSDK found no autopilot"
            telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
            # PX4's parameters as MAVSDK reads them (INT32 bytewise in the float field).
            param, profile = Param(system), host.endpoints[0].profile
            assert param.get_param_int("COM_OBL_RC_ACT") == 0
            assert param.get_param_float("MPC_XY_VEL_MAX") == pytest.approx(12.0)
            param.set_param_int("COM_OBL_RC_ACT", 5)
            param.set_param_float("COM_OF_LOSS_T", 2.0)
            assert profile.params["COM_OBL_RC_ACT"] == 5.0 and profile.params["COM_OF_LOSS_T"] == 2.0
            assert wait_for(lambda: telemetry.health().is_armable, 5.0), telemetry.health()
            action.arm()
            offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -1.0, 0.0))  # PX4 wants a stream first
            offboard.start()  # raises OffboardError if the simhost denies OFFBOARD
            assert wait_for(lambda: telemetry.flight_mode() == FlightMode.OFFBOARD, 3.0)
            assert wait_for(lambda: telemetry.position().relative_altitude_m > 2.0, 10.0)
            offboard.set_velocity_ned(VelocityNedYaw(2.0, -1.0, 0.0, 90.0))

            def following() -> bool:
                vel = telemetry.velocity_ned()
                return (
                    abs(vel.north_m_s - 2.0) < 0.1
                    and abs(vel.east_m_s + 1.0) < 0.1
                    and abs(vel.down_m_s) < 0.1
                    and abs(telemetry.heading().heading_deg - 90.0) < 3.0
                )

            assert wait_for(following, 10.0), (telemetry.velocity_ned(), telemetry.heading())
            assert host.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.1)  # the vehicle, not its report
            assert host.endpoints[0].profile.rejected["type_mask"] == 0
            offboard.stop()
        finally:
            gcs.destroy()
