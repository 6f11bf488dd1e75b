"""Every type_mask family of SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT, per autopilot profile,
bytes in / bytes out on a virtual clock (simhost/setpoints.py, simhost/profiles.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mavlink_harness import SimVehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_mavlink_profiles import CUSTOM, SET_MODE, ardupilot_flying

from simhost.setpoints import decode, global_to_local_ned, rotate_body_to_ned

R = mavlink
LOCAL = R.MAV_FRAME_LOCAL_NED
# MAVSDK's masks (mavsdk/src/plugins/offboard/offboard_impl.cpp) and ArduPilot's documented ones.
VELOCITY_YAW = 0x09C7  # VelocityNedYaw: velocity + yaw
VELOCITY_YAW_RATE = 0x05C7  # VelocityBodyYawspeed: velocity + yaw rate
VELOCITY_ONLY = 0x0DC7  # our bridge
POSITION_YAW = 0x09F8  # PositionNedYaw
POSITION_ONLY = 0x0DF8
POSITION_VELOCITY = 0x09C0  # PositionNedYaw + VelocityNedYaw
ACCELERATION = 0x0C3F  # AccelerationNed
POSITION_ACCELERATION = 0x0838  # no velocity: PX4 flies it, ArduPilot stops


def target(
    v: SimVehicle,
    type_mask: int,
    frame: int = LOCAL,
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0),
    vel: tuple[float, float, float] = (0.0, 0.0, 0.0),
    acc: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw: float = 0.0,
    yaw_rate: float = 0.0,
) -> list:
    return v.send(
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, frame, type_mask, *pos, *vel, *acc, yaw, yaw_rate
        )
    )


def global_target(v: SimVehicle, frame: int, lat: float, lon: float, alt_m: float, type_mask: int) -> list:
    return v.send(
        mavlink.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, type_mask, int(lat * 1e7), int(lon * 1e7), alt_m, 0, 0, 0, 0, 0, 0, 0, 0
        )
    )


def px4_offboard(mask: int = VELOCITY_YAW, **fields: object) -> SimVehicle:
    """A PX4 vehicle armed in OFFBOARD, climbed to ~5 m on a stream of ``mask`` setpoints."""
    v = SimVehicle("px4", prearm_delay_s=0.0)
    climb = lambda: target(v, VELOCITY_YAW, vel=(0.0, 0.0, -2.0))  # noqa: E731
    v.run(0.3, every_s=0.05, action=climb)
    assert v.command(SET_MODE, CUSTOM, 6, 0) == R.MAV_RESULT_ACCEPTED
    assert v.command(R.MAV_CMD_COMPONENT_ARM_DISARM, 1) == R.MAV_RESULT_ACCEPTED
    v.run(2.5, every_s=0.05, action=climb)
    assert v.profile.landed_state == R.MAV_LANDED_STATE_IN_AIR
    return v


# -- ArduPilot Copter GUIDED -----------------------------------------------------------------


def test_ardupilot_velocity_with_yaw_flies_and_turns() -> None:
    v = ardupilot_flying()
    v.run(3.0, every_s=0.1, action=lambda: target(v, VELOCITY_YAW, vel=(2.0, 0.0, 0.0), yaw=math.pi / 2))
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.05)
    assert v.profile.yaw_rad == pytest.approx(math.pi / 2, abs=0.02)
    att = v.last("ATTITUDE")
    assert att.yaw == pytest.approx(math.pi / 2, abs=0.05)
    assert v.last("GLOBAL_POSITION_INT").hdg == pytest.approx(9000, abs=300)


def test_ardupilot_yaw_rate_turns_at_that_rate_and_stops_after_guid_timeout() -> None:
    v = ardupilot_flying()
    v.run(1.0, every_s=0.1, action=lambda: target(v, VELOCITY_YAW_RATE, yaw_rate=0.5))
    assert v.profile.yaw_rad == pytest.approx(0.5, abs=0.03)
    v.run(3.5)  # GUID_TIMEOUT = 3 s: the yaw rate is dropped with the rest
    turned = v.profile.yaw_rad
    v.run(1.0)
    assert v.profile.yaw_rad == pytest.approx(turned, abs=1e-9)


def test_ardupilot_position_flown_at_wpnav_speed() -> None:
    v = ardupilot_flying()
    target(v, POSITION_YAW, pos=(60.0, 0.0, -5.0))
    speeds = []
    v.run(8.0, every_s=0.1, action=lambda: speeds.append(float(np.linalg.norm(v.fleet.vel_ned_m_s[0]))))
    assert max(speeds) == pytest.approx(10.0, abs=0.1)  # WPNAV_SPEED = 1000 cm/s, below the 15 m/s cap
    v.run(10.0)
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], [60.0, 0.0, -5.0], atol=0.05)


def test_ardupilot_position_velocity_reaches_the_position() -> None:
    v = ardupilot_flying()
    target(v, POSITION_VELOCITY, pos=(8.0, 4.0, -6.0), vel=(1.0, 0.0, 0.0))
    v.run(15.0)  # the feed-forward lapses after GUID_TIMEOUT; the position holds
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], [8.0, 4.0, -6.0], atol=0.05)


def test_ardupilot_acceleration_setpoint_accelerates_then_times_out() -> None:
    v = ardupilot_flying()
    v.run(2.0, every_s=0.1, action=lambda: target(v, ACCELERATION, acc=(1.0, 0.0, 0.0)))
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.15)  # dv/dt = a through the lag
    v.run(4.5)  # past GUID_TIMEOUT: ArduPilot zeroes the targets and the copter stops
    assert abs(v.fleet.vel_ned_m_s[0, 0]) < 0.05


def test_ardupilot_body_frame_velocity_is_along_the_heading() -> None:
    v = ardupilot_flying()
    v.run(3.0, every_s=0.1, action=lambda: target(v, VELOCITY_YAW, yaw=math.pi / 2))  # face east
    v.run(1.5, every_s=0.1, action=lambda: target(v, VELOCITY_YAW_RATE, R.MAV_FRAME_BODY_NED, vel=(2, 0, 0)))
    np.testing.assert_allclose(v.fleet.vel_ned_m_s[0], [0.0, 2.0, 0.0], atol=0.05)


def test_ardupilot_local_offset_position_is_from_where_it_is() -> None:
    v = ardupilot_flying()
    start = np.array(v.fleet.pos_ned_m[0])
    target(v, POSITION_ONLY, R.MAV_FRAME_LOCAL_OFFSET_NED, pos=(3.0, -2.0, 1.0))
    v.run(10.0)
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], start + [3.0, -2.0, 1.0], atol=0.05)


@pytest.mark.parametrize(
    ("frame", "alt_m", "down_m"),
    [(R.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 8.0, -8.0), (R.MAV_FRAME_GLOBAL_INT, 488.0 + 7.0, -7.0)],
)
def test_global_int_position_is_around_home(frame: int, alt_m: float, down_m: float) -> None:
    v = ardupilot_flying()
    lat0, lon0, _ = v.endpoint.config.home_lat_lon_alt
    lat = lat0 + math.degrees(10.0 / 6_378_137.0)
    global_target(v, frame, lat, lon0, alt_m, POSITION_ONLY)
    v.run(12.0)
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], [10.0, 0.0, down_m], atol=0.05)
    report = v.last("GLOBAL_POSITION_INT")
    assert report.lat == pytest.approx(lat * 1e7, abs=2)  # the telemetry agrees with the target


def test_ardupilot_force_setpoint_ignored_without_stopping() -> None:
    v = ardupilot_flying()
    v.run(1.0, every_s=0.1, action=lambda: v.velocity((2.0, 0.0, 0.0)))
    target(v, 0x0E3F, acc=(5.0, 0.0, 0.0))
    v.run(0.5)
    assert v.profile.rejected["force"] == 1
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.05)  # the velocity target stands


def test_ardupilot_unusable_type_mask_stops_the_vehicle() -> None:
    v = ardupilot_flying()
    v.run(1.0, every_s=0.1, action=lambda: v.velocity((2.0, 0.0, 0.0)))
    target(v, POSITION_ACCELERATION, pos=(50.0, 0.0, -5.0), acc=(1.0, 0.0, 0.0))
    v.run(3.0)
    assert v.profile.rejected["type_mask"] == 1
    assert np.linalg.norm(v.fleet.vel_ned_m_s[0]) < 0.05  # mode_guided.init(true): holds where it was


def test_the_bridge_velocity_mask_still_flies() -> None:
    v = ardupilot_flying()
    v.run(1.0, every_s=0.05, action=lambda: v.velocity((1.0, -1.0, 0.5)))
    np.testing.assert_allclose(v.fleet.vel_ned_m_s[0], [1.0, -1.0, 0.5], atol=0.02)
    assert v.profile.yaw_rad == 0.0  # yaw ignored: the heading holds


# -- PX4 offboard ----------------------------------------------------------------------------


def test_px4_offboard_starts_on_mavsdk_velocity_ned_yaw() -> None:
    v = px4_offboard()
    v.run(2.0, every_s=0.05, action=lambda: target(v, VELOCITY_YAW, vel=(1.5, 0.5, 0.0), yaw=-1.0))
    np.testing.assert_allclose(v.fleet.vel_ned_m_s[0], [1.5, 0.5, 0.0], atol=0.05)
    assert v.profile.mode_name() == "OFFBOARD"
    assert v.profile.yaw_rad == pytest.approx(-1.0, abs=0.05)  # MPC_YAWRAUTO_MAX 45 deg/s


def test_px4_position_with_acceleration_is_flown() -> None:
    v = px4_offboard()
    v.run(12.0, every_s=0.05, action=lambda: target(v, POSITION_ACCELERATION, pos=(6.0, 2.0, -4.0)))
    np.testing.assert_allclose(v.fleet.pos_ned_m[0], [6.0, 2.0, -4.0], atol=0.05)


def test_px4_position_speed_is_mpc_xy_vel_max() -> None:
    v = px4_offboard()
    speeds: list[float] = []

    def stream() -> None:
        target(v, POSITION_YAW, pos=(200.0, 0.0, -5.0))
        speeds.append(float(np.hypot(*v.fleet.vel_ned_m_s[0, :2])))

    v.run(10.0, every_s=0.05, action=stream)
    assert max(speeds) == pytest.approx(12.0, abs=0.1)


def test_px4_nothing_used_is_no_offboard_signal() -> None:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    v.run(0.5, every_s=0.05, action=lambda: target(v, 0x0FFF))
    assert v.command(SET_MODE, CUSTOM, 6, 0) == R.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.profile.rejected["type_mask"] > 0


def test_px4_refuses_terrain_frame_but_ardupilot_takes_it() -> None:
    px4 = px4_offboard()
    lat0, lon0, _ = px4.endpoint.config.home_lat_lon_alt
    global_target(px4, R.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, lat0, lon0, 5.0, POSITION_ONLY)
    assert px4.profile.rejected["frame"] == 1
    ardu = ardupilot_flying()
    global_target(ardu, R.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, lat0, lon0, 9.0, POSITION_ONLY)
    ardu.run(8.0)
    assert ardu.fleet.pos_ned_m[0, 2] == pytest.approx(-9.0, abs=0.05)  # flat ground at home altitude


# -- the decoder alone -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("mask", "ardupilot_kind", "px4_kind"),
    [
        (VELOCITY_ONLY, "velocity", "velocity"),
        (VELOCITY_YAW, "velocity", "velocity"),
        (POSITION_ONLY, "position", "position"),
        (POSITION_VELOCITY, "position+velocity", "position+velocity"),
        (0x0000, "position+velocity+acceleration", "position+velocity+acceleration"),
        (0x0200 | 0x01C0 | 0x0007, "velocity", "velocity"),  # force bit, acceleration ignored anyway
        (ACCELERATION, "acceleration", "acceleration"),
        (0x0C07, "velocity+acceleration", "velocity+acceleration"),
        (POSITION_ACCELERATION, None, "position+acceleration"),
        (0x0FFF, None, None),
        (0x0001, "velocity+acceleration", "velocity+acceleration"),  # one bit ignores the group
    ],
)
def test_type_mask_families(mask: int, ardupilot_kind: str | None, px4_kind: str | None) -> None:
    for autopilot, kind in (("ardupilot", ardupilot_kind), ("px4", px4_kind)):
        out = decode(autopilot, mask, LOCAL, (1, 2, 3), (4, 5, 6), (7, 8, 9), 0.5, 0.1, np.zeros(3), 0.0)
        assert (out.target.kind if out.target else None) == kind, (autopilot, hex(mask))


def test_body_rotation_and_global_conversion() -> None:
    forward_east = rotate_body_to_ned(np.array([1.0, 0.0, 0.5]), math.pi / 2)
    np.testing.assert_allclose(forward_east, [0, 1, 0.5], atol=1e-12)
    home = (47.0, 8.0, 400.0)
    ned = global_to_local_ned(47.0, 8.0 + 1e-4, 410.0, R.MAV_FRAME_GLOBAL_INT, home)
    assert ned[0] == pytest.approx(0.0) and ned[2] == pytest.approx(-10.0)
    assert ned[1] == pytest.approx(math.radians(1e-4) * 6_378_137.0 * math.cos(math.radians(47.0)))
