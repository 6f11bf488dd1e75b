"""Simhost and bridge over real UDP on loopback (ephemeral ports): start-up, failsafes, signing, garbage."""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import support
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.bridge import Bridge, VehicleLinkConfig
from bridge.startup import Phase, StartupConfig
from simhost.cli import SimhostConfig, build_host
from simhost.host import SimHost

DEADLINE_S = 40.0  # generous: the test machine's 2 cores are shared


def wait_for(predicate: Callable[[], bool], timeout_s: float = DEADLINE_S, step_s: float = 0.02) -> bool:
    return support.wait_for(predicate, timeout_s, step_s)


@contextmanager
def simhost(profiles: tuple[str, ...], key: bytes | None = None) -> Iterator[SimHost]:
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # protocol, not flight: the fast model
        ids=tuple(range(len(profiles))),
        profiles=profiles,
        start_ned_m=tuple((0.0, 5.0 * i, 0.0) for i in range(len(profiles))),
        base_port=0,
        signing_key=key,
        prearm_delay_s=0.5,
    )
    with support.serving(build_host(cfg)) as host:
        yield host


@contextmanager
def bridge(
    host: SimHost,
    ids: tuple[int, ...],
    key: bytes | None = None,
    tlog_dir: Path | None = None,
    agent_timeout_s: float = 60.0,
) -> Iterator[Bridge]:
    t0 = time.monotonic()
    links = [
        VehicleLinkConfig(
            robot_id=i,
            url=f"udpout:127.0.0.1:{host.ports[i]}",
            startup=StartupConfig(takeoff_alt_m=4.0),
            signing_key=key,
            agent_timeout_s=agent_timeout_s,
            tlog_path=tlog_dir / f"vehicle_{i}.tlog" if tlog_dir else None,
        )
        for i in ids
    ]
    with support.running(Bridge(links, "itest", lambda: time.monotonic() - t0)) as b:
        yield b


def streaming(b: Bridge) -> bool:
    return all(link.sequence.phase == Phase.STREAM for link in b.links.values())


def accepted(b: Bridge, robot_id: int, command: int) -> bool:
    return any(
        e.command == command and e.result == mavlink.MAV_RESULT_ACCEPTED
        for e in b.links[robot_id].sequence.events
    )


def test_full_startup_both_profiles_then_setpoint_loss_holds(tmp_path: Path) -> None:
    with simhost(("ardupilot", "px4")) as host:
        ardupilot, px4 = host.endpoints
        with bridge(host, (0, 1), tlog_dir=tmp_path) as b:
            assert wait_for(lambda: streaming(b)), {i: link.sequence.phase for i, link in b.links.items()}
            for command in (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_COMPONENT_ARM_DISARM):
                assert accepted(b, 0, command) and accepted(b, 1, command)
            assert accepted(b, 0, mavlink.MAV_CMD_NAV_TAKEOFF)  # ArduPilot takes off by command
            assert not accepted(b, 1, mavlink.MAV_CMD_NAV_TAKEOFF)  # PX4 climbs in OFFBOARD
            assert ardupilot.profile.mode_name() == "GUIDED" and px4.profile.mode_name() == "OFFBOARD"
            assert np.all(-host.fleet.pos_ned_m[:, 2] > 3.4)
            for link in b.links.values():
                link.on_command([0.0, 2.0, 0.0], b.clock())  # ENU north 2 m/s = NED north
            assert wait_for(lambda: np.all(host.fleet.vel_ned_m_s[:, 0] > 1.8))
        # The bridge is gone: no more setpoints.
        t_stop = time.monotonic()
        assert wait_for(lambda: px4.profile.mode_name() == "AUTO.LOITER", 5.0, 0.005)
        px4_hold_s = time.monotonic() - t_stop
        assert 0.9 <= px4_hold_s <= 1.0 + 0.5, (
            px4_hold_s
        )  # COM_OF_LOSS_T = 1 s (+ one setpoint period + load)
        assert host.fleet.vel_ned_m_s[0, 0] > 1.8  # ArduPilot still flies its last target...
        assert wait_for(lambda: abs(host.fleet.vel_ned_m_s[0, 0]) < 0.1, 8.0, 0.005)
        ardupilot_stop_s = time.monotonic() - t_stop
        assert 3.0 <= ardupilot_stop_s <= 3.0 + 1.5, ardupilot_stop_s  # ...for GUID_TIMEOUT = 3 s, then stops
        assert np.linalg.norm(host.fleet.vel_ned_m_s[1]) < 0.2  # PX4 holding
    for i in (0, 1):
        assert (tmp_path / f"vehicle_{i}.tlog").stat().st_size > 1000


def test_signing_rejects_unsigned_commands() -> None:
    key = os.urandom(32)
    with simhost(("ardupilot", "ardupilot"), key=key) as host:
        with bridge(host, (0,), key=key) as b:
            intruder = mavutil.mavlink_connection(f"udpout:127.0.0.1:{host.ports[1]}", source_system=250)
            try:
                intruder.mav = mavlink.MAVLink(intruder, srcSystem=250, srcComponent=1)
                intruder.first_byte = False
                heard: list[str] = []
                deadline = time.monotonic() + 3.0
                while time.monotonic() < deadline:
                    intruder.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    intruder.mav.command_long_send(
                        2, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                    )
                    msg = intruder.recv_match(blocking=True, timeout=0.2)
                    if msg is not None:
                        heard.append(msg.get_type())
                assert heard == []  # not a peer: no ack, no telemetry
                assert host.endpoints[1].stats.dropped["bad_signature"] >= 10
                assert not host.endpoints[1].profile.armed
            finally:
                intruder.close()
            # The signed bridge on the same host got everything through.
            assert wait_for(lambda: streaming(b))
            assert host.endpoints[0].stats.dropped["bad_signature"] == 0


def test_garbage_leaves_the_other_vehicles_served() -> None:
    rng = np.random.default_rng(3)
    with simhost(("px4", "ardupilot")) as host, bridge(host, (1,)) as b:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
            valid = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
            bad_crc = valid[:-1] + bytes([valid[-1] ^ 0x55])
            nan_sp = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, 1, 0x0DC7, 0, 0, 0, float("nan"), 1e9, -1e9, 0, 0, 0, 0, 0
            ).pack(gcs)
            t_end = time.monotonic() + 3.0
            sent = 0
            while time.monotonic() < t_end:
                blob = bytes(rng.integers(0, 256, int(rng.integers(1, 600)), dtype=np.uint8))
                for payload in (blob, bad_crc, nan_sp, valid[:7], b"\xfd" + blob):
                    sock.sendto(payload, ("127.0.0.1", host.ports[0]))
                    sent += 1
                time.sleep(0.0005)
            assert wait_for(lambda: streaming(b))  # vehicle 1 was served throughout
            assert host.endpoints[0].stats.dropped.total() > 100
            assert host.endpoints[0].profile.rejected["absurd_value"] > 0
            assert np.all(np.isfinite(host.fleet.pos_ned_m))
            # Vehicle 0 itself still answers a valid command (resent like a GCS would: the flood may
            # still fill its socket buffer, where UDP drops what does not fit).
            sock.settimeout(0.2)
            parser = mavlink.MAVLink(None)
            acks: list[mavlink.MAVLink_message] = []
            deadline = time.monotonic() + 10.0
            while not acks and time.monotonic() < deadline:
                sock.sendto(
                    mavlink.MAVLink_command_long_message(1, 1, 511, 0, 32, 1e5, 0, 0, 0, 0, 0).pack(gcs),
                    ("127.0.0.1", host.ports[0]),
                )
                # read for 0.2 s, then resend: telemetry keeps the socket busy, so waiting for a
                # receive timeout would never resend a command the flood's leftovers swallowed
                resend_at = time.monotonic() + 0.2
                try:
                    while not acks and time.monotonic() < resend_at:
                        data, _ = sock.recvfrom(65535)
                        acks += [
                            m
                            for m in parser.parse_buffer(data) or []
                            if m.get_type() == "COMMAND_ACK" and m.command == 511
                        ]
                except TimeoutError:
                    continue
            assert acks and acks[0].result == mavlink.MAV_RESULT_ACCEPTED
        finally:
            sock.close()
    assert sent > 100


@pytest.mark.parametrize("profile", ["ardupilot", "px4"])
def test_vehicle_silence_reconnects_and_resumes(profile: str) -> None:
    with simhost((profile,)) as host:
        t0 = time.monotonic()
        link_cfg = VehicleLinkConfig(
            robot_id=0,
            url=f"udpout:127.0.0.1:{host.ports[0]}",
            startup=StartupConfig(takeoff_alt_m=3.0),
            vehicle_timeout_s=1.0,
        )
        b = Bridge([link_cfg], "itest", lambda: time.monotonic() - t0)
        stop = threading.Event()
        thread = threading.Thread(target=b.run, args=(stop,), daemon=True)
        thread.start()
        try:
            assert wait_for(lambda: streaming(b))
            link = b.links[0]
            # Silence the vehicle: forget the bridge as a peer for 2 s (as a radio drop would).
            silent_from = time.monotonic() - t0
            host.peers[0].clear()
            real_peers, host.peers[0] = host.peers[0], _Deaf()
            assert wait_for(lambda: link.stats.reconnects >= 1, 10.0)

            def restarted() -> bool:  # back to waiting for a heartbeat after the silence began
                return any(e.t >= silent_from and e.phase == "wait_heartbeat" for e in link.sequence.events)

            # the reconnect and the sequence's restart are logged a moment apart: wait, don't race
            assert wait_for(restarted, 10.0), link.sequence.events[-5:]
            host.peers[0] = real_peers
            assert wait_for(lambda: streaming(b))
        finally:
            stop.set()
            thread.join(10)


class _Deaf(dict):
    """A peer table that never remembers anyone: the vehicle sends nothing."""

    def __setitem__(self, key: object, value: object) -> None:
        return None


class _Sample:
    """What Bridge._on_sample reads of a Zenoh sample."""

    def __init__(self, payload: bytes, key: str) -> None:
        self.payload = self
        self._bytes = payload
        self.key_expr = key

    def to_bytes(self) -> bytes:
        return self._bytes


def test_new_commands_go_out_at_once_and_the_stream_never_falls_below_its_rate() -> None:
    from swarm.messages import VelocityCommand

    with simhost(("ardupilot",)) as host, bridge(host, (0,)) as b:
        assert wait_for(lambda: streaming(b))
        link = b.links[0]
        # no agent: the latest (zero) command is repeated at the stream's 20 Hz
        n0, t0 = link.stats.setpoints_sent, time.monotonic()
        time.sleep(1.0)
        repeats_hz = (link.stats.setpoints_sent - n0) / (time.monotonic() - t0)
        assert 17.0 <= repeats_hz <= 23.0, repeats_hz
        # an agent at 40 Hz: every command is forwarded when it arrives (up to 4x the rate)
        n1, t1 = link.stats.setpoints_sent, time.monotonic()
        for seq in range(1, 41):
            cmd = VelocityCommand(0, seq, b.clock(), (0.0, 1.0, 0.0))
            b._on_sample(_Sample(cmd.to_bytes(), cmd.key("itest")))
            time.sleep(0.025)
        sent, span = link.stats.setpoints_sent - n1, time.monotonic() - t1
        # each command went out (repeating at 20 Hz alone would have sent ~20 per second)
        assert sent >= 40 - 2, (sent, span)
        assert span < 1.9, span  # else 20 Hz repeats alone could reach 38: the test would prove nothing
        assert link.stats.command_ages >= 38
        assert link.stats.command_age_mean_s < 0.015, link.stats.command_age_mean_s  # sent at once
