"""``--udpout``: a simhost vehicle sends to a ground station's port from boot on, as SITL does,
over real UDP on loopback, and answers it on the same socket."""

from __future__ import annotations

import socket
import threading

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from simhost.cli import SimhostConfig, build_host

R = mavlink
SET_MODE = R.MAV_CMD_DO_SET_MODE
CUSTOM = float(R.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)


def test_udpout_sends_to_a_ground_station_that_never_spoke() -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(5.0)
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=(0,), profiles=("px4",), start_ned_m=((0.0, 0.0, 0.0),), base_port=0,
        udpout=("127.0.0.1", gcs.getsockname()[1]), udpout_shared=True,
    )  # fmt: skip
    host = build_host(cfg)
    stop = threading.Event()
    thread = threading.Thread(target=host.run, args=(stop,), daemon=True)
    thread.start()
    try:
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        heartbeat = None
        while heartbeat is None:
            data, addr = gcs.recvfrom(65535)  # socket.timeout fails the test
            assert addr[1] == host.ports[0]  # from the vehicle's own socket, so replies reach it
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    heartbeat = msg
        assert heartbeat.autopilot == R.MAV_AUTOPILOT_PX4
        # And it listens on the same socket: a command sent back is acked to us.
        gcs_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        arm = mavlink.MAVLink_command_long_message(1, 1, SET_MODE, 0, CUSTOM, 4, 3, 0, 0, 0, 0)
        gcs.sendto(arm.pack(gcs_mav), ("127.0.0.1", host.ports[0]))
        ack = None
        while ack is None:
            data, _ = gcs.recvfrom(65535)
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "COMMAND_ACK" and msg.command == SET_MODE:
                    ack = msg
        assert ack.result == R.MAV_RESULT_ACCEPTED
        assert host.stats.datagrams_out > 0
    finally:
        stop.set()
        thread.join(5.0)
        host.close()
        gcs.close()
