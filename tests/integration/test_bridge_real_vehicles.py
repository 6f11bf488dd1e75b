"""The bridge against vehicles it did not start (issue 10), over real UDP on loopback.

Each vehicle is a simhost endpoint standing in for a SITL: keys installed with SETUP_SIGNING,
keys that do not match (reported in one line, not a silent reconnect loop), vehicles without a
key, and each vehicle's offset measured from its HOME_POSITION against the swarm's home.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import support
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.bridge import Bridge, VehicleLinkConfig, phase_label
from bridge.frames import VehicleTransform
from bridge.startup import Phase, StartupConfig
from simhost.cli import SimhostConfig, build_host
from simhost.host import SimHost

DEADLINE_S = 40.0  # generous: the test machine's 2 cores are shared
HOME = (47.397742, 8.545594, 488.0)


@contextmanager
def simhost(count: int, key: bytes | None = None) -> Iterator[SimHost]:
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=tuple(range(count)),
        profiles=("ardupilot",) * count,
        start_ned_m=tuple((3.0 * i, -4.0 * i, 0.0) for i in range(count)),
        base_port=0,
        signing_key=key,
        prearm_delay_s=0.5,
        home=HOME,
    )
    with support.serving(build_host(cfg)) as host:
        yield host


@contextmanager
def bridge(host: SimHost, **link: object) -> Iterator[Bridge]:
    t0 = time.monotonic()
    links = [
        VehicleLinkConfig(
            robot_id=i,
            url=f"udpout:127.0.0.1:{port}",
            startup=StartupConfig(takeoff_alt_m=4.0),
            agent_timeout_s=60.0,
            vehicle_timeout_s=2.0,
            **link,  # type: ignore[arg-type]
        )
        for i, port in enumerate(host.ports)
    ]
    with support.running(Bridge(links, "itest", lambda: time.monotonic() - t0)) as b:
        yield b


def test_setup_signing_installs_the_runs_key_on_a_vehicle_without_one() -> None:
    key = os.urandom(32)
    with simhost(1) as host, bridge(host, signing_key=key, setup_signing=True) as b:
        link = b.links[0]
        assert support.wait_for(lambda: link.sequence.phase == Phase.STREAM, DEADLINE_S), phase_label(link)
        assert link.key_confirmed
        assert host.endpoints[0].mav.signing.secret_key == key
        assert host.endpoints[0].mav.signing.sign_outgoing
        assert link.stats.dropped["bad_signature"] == 0


@contextmanager
def keyed_vehicle(key: bytes) -> Iterator[int]:
    """A vehicle that signs with ``key`` and answers whoever wrote to it (as a TCP SITL does):
    a real UDP socket sending HEARTBEATs; yields its port."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
    stop = threading.Event()

    def serve() -> None:
        peer = None
        while not stop.is_set():
            try:
                _, peer = sock.recvfrom(4096)
            except TimeoutError:
                pass
            if peer is not None:
                hb = mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0, 3
                )
                sock.sendto(hb.pack(mav), peer)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield sock.getsockname()[1]
    finally:
        stop.set()
        thread.join(5)
        sock.close()


def test_a_vehicle_with_another_key_is_reported_once_not_reconnected_silently(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.ERROR, logger="bridge")
    with keyed_vehicle(os.urandom(32)) as port:
        t0 = time.monotonic()
        cfg = VehicleLinkConfig(
            robot_id=0, url=f"udpout:127.0.0.1:{port}", signing_key=os.urandom(32), vehicle_timeout_s=1.0
        )
        with support.running(Bridge([cfg], "itest", lambda: time.monotonic() - t0)) as b:
            link = b.links[0]
            # several vehicle timeouts: the link reconnects meanwhile
            assert support.wait_for(lambda: link.stats.reconnects >= 2, DEADLINE_S)
            assert link.stats.dropped["bad_signature"] > 5
            assert link.sequence.phase == Phase.WAIT_HEARTBEAT
            label = phase_label(link)
    lines = [r.getMessage() for r in caplog.records if "signature" in r.getMessage()]
    assert len(lines) == 2, lines  # the finding, and once why the reconnects go on
    assert "vehicle 0" in lines[0] and "another key" in lines[0] and "setup_signing" in lines[0]
    assert "reconnecting, but" in lines[1]
    assert label == "wait_heartbeat (frames fail the signature check: it holds another key)"


def test_a_vehicle_without_a_key_is_named_as_unsigned(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.ERROR, logger="bridge")
    with simhost(1) as host, bridge(host, signing_key=os.urandom(32)) as b:
        link = b.links[0]
        assert support.wait_for(lambda: link.problem is not None, DEADLINE_S)
        assert link.problem is not None and "unsigned" in link.problem
        assert not host.endpoints[0].profile.armed  # never commanded: its frames were not trusted
    lines = [r.getMessage() for r in caplog.records if "unsigned" in r.getMessage()]
    assert len(lines) == 1 and "unsigned = true" in lines[0], lines


def test_each_vehicles_origin_is_measured_from_its_home_and_poses_wait_for_it() -> None:
    # Swarm home 20 m north and 10 m west of the vehicles' shared local origin; the swarm's
    # z = 0 flies 10 m above that home.
    north, east = 20.0, -10.0
    swarm_home = (
        HOME[0] + np.degrees(north / 6_378_137.0),
        HOME[1] + np.degrees(east / (6_378_137.0 * np.cos(np.radians(HOME[0])))),
        HOME[2],
    )
    poses: list[tuple[int, np.ndarray]] = []
    with simhost(2) as host:
        t0 = time.monotonic()
        links = [
            VehicleLinkConfig(
                robot_id=i,
                url=f"udpout:127.0.0.1:{port}",
                transform=VehicleTransform((0.0, 0.0, 10.0)),
                startup=StartupConfig(takeoff_alt_m=2.0),
                agent_timeout_s=60.0,
                swarm_home_geo=swarm_home,
                initial_up_m=1.5,
            )
            for i, port in enumerate(host.ports)
        ]
        b = Bridge(links, "itest", lambda: time.monotonic() - t0)
        for link in b.links.values():
            link.publish_pose = lambda i, t, p, v: poses.append((i, tuple(p)))
        with support.running(b):
            assert support.wait_for(
                lambda: all(link.sequence.phase == Phase.STREAM for link in b.links.values()), DEADLINE_S
            )
            assert support.wait_for(lambda: {i for i, _ in poses} == {0, 1}, DEADLINE_S)
            for link in b.links.values():
                # the swarm origin in the local ENU frame: east -10, north 20, up 10
                assert link.transform.origin_enu_m == pytest.approx((east, north, 10.0), abs=0.02)
                assert link.sequence.config.takeoff_alt_m == pytest.approx(11.5)
            last = {i: p for i, p in poses}
            for i in (0, 1):
                start_ned = np.array([3.0 * i, -4.0 * i])
                # swarm ENU = local ENU - origin: x = east_local - east, y = north_local - north
                expected_xy = np.array([start_ned[1] - east, start_ned[0] - north])
                assert last[i][:2] == pytest.approx(expected_xy, abs=0.3)


def test_the_start_barrier_says_why_a_vehicle_will_not_arm_over_zenoh() -> None:
    import zenoh

    from swarm.barrier import ReadyWatcher
    from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

    endpoint = tcp_endpoint(free_tcp_port())
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=(0,), profiles=("ardupilot",), start_ned_m=((0.0, 0.0, 0.0),), base_port=0, prearm_delay_s=600.0
    )
    with (
        support.serving(build_host(cfg)) as host,
        zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as launcher_side,
        zenoh.open(zenoh_config(mode="peer", connect=[endpoint], listen=[])) as bridge_side,
    ):
        watcher = ReadyWatcher(launcher_side, "itest")
        t0 = time.monotonic()
        link = VehicleLinkConfig(robot_id=0, url=f"udpout:127.0.0.1:{host.ports[0]}", agent_timeout_s=60.0)
        b = Bridge([link], "itest", lambda: time.monotonic() - t0, bridge_side)
        try:
            with support.running(b):
                expected = {("vehicle", 0)}
                wanted = "bridge: vehicle 0 in arm (PreArm: EKF3 still initialising)"
                assert support.wait_for(lambda: watcher.describe(expected) == wanted, DEADLINE_S), (
                    watcher.describe(expected)
                )
        finally:
            watcher.close()
