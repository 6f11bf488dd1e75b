"""The bridge between real Zenoh sessions and a real-UDP simhost: commands in ENU, poses back in ENU."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np
import pytest
import support
import zenoh

from bridge.bridge import Bridge, VehicleLinkConfig
from bridge.frames import VehicleTransform
from bridge.startup import Phase, StartupConfig
from simhost.cli import SimhostConfig, build_host
from swarm.messages import RejectCounter, SequenceGuard, VehiclePose, VelocityCommand, decode_or_count, keys
from swarm.zenoh_session import free_tcp_port, tcp_endpoint, zenoh_config

SWARM = "mavz"
DEADLINE_S = 40.0


def wait_for(predicate: Callable[[], bool], timeout_s: float = DEADLINE_S) -> bool:
    return support.wait_for(predicate, timeout_s, 0.02)


def test_bridge_flies_agent_commands_and_publishes_poses(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.INFO, logger="bridge")
    endpoint = tcp_endpoint(free_tcp_port())
    host = build_host(
        SimhostConfig(
            dynamics="ideal-lag",  # protocol, not flight: the fast model
            ids=(4,), profiles=("px4",), start_ned_m=((1.0, 2.0, 0.0),), base_port=0, prearm_delay_s=0.2
        )
    )
    stop = threading.Event()
    threads = [threading.Thread(target=host.run, args=(stop,), daemon=True)]
    origin = (0.0, 0.0, 5.0)
    with (
        zenoh.open(zenoh_config(mode="peer", listen=[endpoint])) as agent_side,
        zenoh.open(zenoh_config(mode="peer", connect=[endpoint], listen=[])) as bridge_side,
    ):
        t0 = time.monotonic()
        clock = lambda: time.monotonic() - t0  # noqa: E731
        b = Bridge(
            [
                VehicleLinkConfig(
                    robot_id=4,
                    url=f"udpout:127.0.0.1:{host.ports[0]}",
                    transform=VehicleTransform(origin),
                    startup=StartupConfig(takeoff_alt_m=5.0),
                    agent_timeout_s=0.5,
                    max_speed_m_s=3.0,
                )
            ],
            SWARM,
            clock,
            bridge_side,
        )
        threads.append(threading.Thread(target=b.run, args=(stop,), daemon=True))
        poses: list[VehiclePose] = []
        # every pose the bridge publishes must decode and arrive in order, as an agent checks it
        rejects, pose_guard = RejectCounter(), SequenceGuard()

        def on_pose(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            pose = decode_or_count(VehiclePose, payload, sample.key_expr, rejects, pose_guard)
            if pose is not None:
                poses.append(pose)

        sub = agent_side.declare_subscriber(keys.pose(SWARM, 4), on_pose)
        pub = agent_side.declare_publisher(keys.cmd(SWARM, 4))
        for thread in threads:
            thread.start()
        try:
            link = b.links[4]
            assert wait_for(lambda: link.sequence.phase == Phase.STREAM), link.sequence.phase
            assert wait_for(lambda: len(poses) > 10)
            tokens = [
                str(r.ok.key_expr)
                for r in agent_side.liveliness().get(keys.alive_all(SWARM, "bridge"))
                if r.ok
            ]
            assert tokens == [keys.alive(SWARM, "bridge", 4)]
            # Vehicle local NED (1, 2, -5) = local ENU (2, 1, 5) = swarm ENU (2, 1, 0).
            np.testing.assert_allclose(poses[-1].pos_enu_m, [2.0, 1.0, 0.0], atol=0.6)
            seq = 0

            def command(vel_enu: tuple[float, float, float], duration_s: float) -> None:
                nonlocal seq
                end = time.monotonic() + duration_s
                while time.monotonic() < end:
                    seq += 1
                    pub.put(VelocityCommand(4, seq, clock(), vel_enu).to_bytes())
                    time.sleep(0.02)

            start = np.array(poses[-1].pos_enu_m)
            command((10.0, 0.0, 0.0), 2.0)  # east, saturated to 3 m/s by the bridge
            moved = np.array(poses[-1].pos_enu_m) - start
            assert moved[0] > 2.5 and abs(moved[1]) < 0.5 and abs(moved[2]) < 0.5
            assert np.linalg.norm(host.fleet.vel_ned_m_s[0]) <= 3.0 + 1e-6
            assert poses[-1].vel_enu_m_s[0] == pytest.approx(3.0, abs=0.3)
            assert np.max(np.abs(np.subtract(link.last_setpoint_ned_m_s, [0.0, 3.0, 0.0]))) < 1e-9
            # Agent falls silent: zero velocity within the agent timeout, and the log says so.
            assert wait_for(lambda: np.linalg.norm(host.fleet.vel_ned_m_s[0]) < 0.1, 5.0)
            assert link.stats.agent_silences >= 1
            assert any("agent silent" in r.getMessage() for r in caplog.records)
            assert b.rejects.total == 0 and rejects.total == 0
            assert len(poses) > 10 and pose_guard.rejected == 0
            # a malformed command is dropped and counted by the bridge, which keeps serving
            count = len(poses)
            pub.put(b"not a velocity command")
            assert wait_for(lambda: b.rejects.total == 1, 5.0), b.rejects.as_dict()
            assert wait_for(lambda: len(poses) > count + 5, 5.0)
            assert rejects.total == 0
        finally:
            stop.set()
            for thread in threads:
                thread.join(10)
            sub.undeclare()
            pub.undeclare()
            host.close()
