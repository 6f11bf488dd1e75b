"""The parameter protocol, MAVLink FTP's NAK and ``--udpout`` parsing of the simhost, bytes in /
bytes out on a virtual clock (the real-UDP ``--udpout`` test is in tests/integration)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from mavlink_harness import SimVehicle
from pymavlink.dialects.v20 import ardupilotmega as mavlink
from test_mavlink_profiles import ardupilot_flying
from test_mavlink_setpoints import VELOCITY_YAW, px4_offboard, target

from simhost.cli import build_parser, config_from_args, parse_udpout
from simhost.params import ARDUPILOT_PARAMS, PX4_PARAMS

R = mavlink
TABLES = {"ardupilot": ARDUPILOT_PARAMS, "px4": PX4_PARAMS}


def param_set(v: SimVehicle, name: str, wire_value: float, param_type: int = R.MAV_PARAM_TYPE_REAL32) -> list:
    replies = v.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), wire_value, param_type))
    return [m for m in replies if m.get_type() == "PARAM_VALUE"]


def int_as_float_bytes(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_param_request_list_sends_the_whole_table(profile: str) -> None:
    v = SimVehicle(profile)
    replies = v.send(mavlink.MAVLink_param_request_list_message(1, 1))
    values = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    table = TABLES[profile]
    assert len(values) == len(table)
    assert [m.param_index for m in values] == list(range(len(table)))
    assert {m.param_count for m in values} == {len(table)}
    assert [m.param_id for m in values] == [spec.name for spec in table]
    assert [m.param_type for m in values] == [spec.param_type for spec in table]


def test_integer_encoding_c_cast_on_ardupilot_bytewise_on_px4() -> None:
    ardu = SimVehicle("ardupilot")
    (sysid,) = [
        m
        for m in ardu.send(mavlink.MAVLink_param_request_read_message(1, 1, b"SYSID_THISMAV", -1))
        if m.get_type() == "PARAM_VALUE"
    ]
    assert sysid.param_type == R.MAV_PARAM_TYPE_INT16 and sysid.param_value == 1.0  # the vehicle's id
    px4 = SimVehicle("px4")
    (action,) = [
        m
        for m in px4.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 4))  # by index
        if m.get_type() == "PARAM_VALUE"
    ]
    assert action.param_id == "COM_OBL_RC_ACT" and action.param_type == R.MAV_PARAM_TYPE_INT32
    (changed,) = param_set(px4, "COM_OBL_RC_ACT", int_as_float_bytes(4), R.MAV_PARAM_TYPE_INT32)
    assert struct.unpack("<i", struct.pack("<f", changed.param_value))[0] == 4
    assert px4.profile.params["COM_OBL_RC_ACT"] == 4.0


@pytest.mark.parametrize(("name", "value"), [("GUID_TIMEOUT", 50.0), ("DISARM_DELAY", 2.5), ("NOPE", 1.0)])
def test_bad_param_set_refused_and_answered_with_the_unchanged_value(name: str, value: float) -> None:
    v = SimVehicle("ardupilot")
    before = dict(v.profile.params)
    replies = param_set(v, name, value)
    assert v.profile.params == before
    assert v.profile.rejected["param_set"] == 1
    if name != "NOPE":  # an unknown name gets no PARAM_VALUE, as on both autopilots
        assert [m.param_value for m in replies] == [before[name]]


def test_guid_timeout_set_by_param_changes_when_the_copter_stops() -> None:
    v = ardupilot_flying()
    assert [m.param_value for m in param_set(v, "GUID_TIMEOUT", 1.0)] == [1.0]
    v.velocity((2.0, 0.0, 0.0))
    v.run(0.9)
    assert v.fleet.vel_ned_m_s[0, 0] == pytest.approx(2.0, abs=0.1)
    v.run(1.0)  # past the new 1 s (the default 3 s would still fly)
    assert abs(v.fleet.vel_ned_m_s[0, 0]) < 0.2


def test_wpnav_speed_set_by_param_limits_position_flight() -> None:
    v = ardupilot_flying()
    param_set(v, "WPNAV_SPEED", 300.0)
    target(v, 0x0DF8, pos=(40.0, 0.0, -5.0))
    speeds: list[float] = []
    v.run(6.0, every_s=0.1, action=lambda: speeds.append(float(v.fleet.vel_ned_m_s[0, 0])))
    assert max(speeds) == pytest.approx(3.0, abs=0.05)


def test_fs_gcs_enable_lands_when_the_ground_station_goes_silent() -> None:
    v = ardupilot_flying()
    heartbeat = mavlink.MAVLink_heartbeat_message(R.MAV_TYPE_GCS, R.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    v.run(6.0, every_s=1.0, action=lambda: v.send(heartbeat))
    assert v.profile.mode_name() == "GUIDED"  # FS_GCS_ENABLE = 0: silence is fine
    param_set(v, "FS_GCS_ENABLE", 1.0, R.MAV_PARAM_TYPE_INT8)
    v.send(heartbeat)
    v.run(4.9)
    assert v.profile.mode_name() == "GUIDED"  # FS_GCS_TIMEOUT = 5 s not yet over
    v.run(0.2)
    assert v.profile.mode_name() == "LAND"
    assert any("GCS Failsafe" in t for t in v.texts())


def test_com_obl_rc_act_land_makes_offboard_loss_land() -> None:
    v = px4_offboard()
    param_set(v, "COM_OBL_RC_ACT", int_as_float_bytes(4), R.MAV_PARAM_TYPE_INT32)
    v.run(0.5, every_s=0.05, action=lambda: target(v, VELOCITY_YAW))
    v.run(1.1)  # COM_OF_LOSS_T = 1 s
    assert v.profile.mode_name() == "AUTO.LAND"
    assert any("offboard signal lost, Land" in t for t in v.texts())


def test_default_offboard_loss_is_hold() -> None:
    v = px4_offboard()
    v.run(1.1)
    assert v.profile.mode_name() == "AUTO.LOITER"


def test_ftp_is_answered_with_a_nak_matching_the_request() -> None:
    v = SimVehicle("ardupilot")
    request = bytearray(251)
    request[0:2] = (41).to_bytes(2, "little")
    request[2], request[3], request[4] = 0, 4, len(b"@PARAM/param.pck")  # session 0, OpenFileRO
    request[12 : 12 + 16] = b"@PARAM/param.pck"
    replies = v.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, request))
    (nak,) = [m for m in replies if m.get_type() == "FILE_TRANSFER_PROTOCOL"]
    payload = bytes(nak.payload)
    assert int.from_bytes(payload[0:2], "little") == 42  # seq + 1
    assert payload[3] == 129 and payload[5] == 4 and payload[12] == 10  # NAK, of OpenFileRO, FileNotFound
    assert nak.target_system == 255 and nak.target_component == 191


def test_parse_udpout_names_the_flag() -> None:
    assert parse_udpout("127.0.0.1:14550") == ("127.0.0.1", 14550)
    for bad in ("14550", "host:", "host:0", "host:70000", ":14550"):
        with pytest.raises(ValueError, match="--udpout"):
            parse_udpout(bad)
    cfg = config_from_args(build_parser().parse_args(["--ids", "0-2", "--udpout", "localhost:14550"]))
    assert [cfg.udpout_of(i) for i in cfg.ids] == [("localhost", 14550 + i) for i in range(3)]
    argv = ["--ids", "0-2", "--udpout", "h:9", "--udpout-shared"]
    shared = config_from_args(build_parser().parse_args(argv))
    assert {shared.udpout_of(i) for i in shared.ids} == {("h", 9)}


def test_home_position_is_where_the_vehicle_started() -> None:
    from simhost.host import EndpointConfig, MavlinkEndpoint
    from simhost.profiles import make_profile

    endpoint = MavlinkEndpoint(EndpointConfig(system_id=3), make_profile("ardupilot"))
    endpoint.update_state(np.array([10.0, 5.0, 0.0]), np.zeros(3), np.zeros(3))
    endpoint.update_state(np.array([12.0, 5.0, -3.0]), np.zeros(3), np.zeros(3))  # it has moved since
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    request = mavlink.MAVLink_command_long_message(
        3, 1, R.MAV_CMD_REQUEST_MESSAGE, 0, R.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
    )
    endpoint.receive(request.pack(gcs), 1.0)
    replies = [m for buf in endpoint.poll(1.0) for m in gcs.parse_buffer(buf) or []]
    (home,) = [m for m in replies if m.get_type() == "HOME_POSITION"]
    lat0, lon0, alt0 = endpoint.config.home_lat_lon_alt
    assert (home.x, home.y, home.z) == (10.0, 5.0, 0.0)
    assert home.latitude == pytest.approx((lat0 + np.degrees(10.0 / 6_378_137.0)) * 1e7, abs=1)
    assert home.altitude == pytest.approx(alt0 * 1000, abs=1)
