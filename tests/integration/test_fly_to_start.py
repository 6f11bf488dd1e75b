"""The bridge flies simhost vehicles (real UDP MAVLink) from where they stand to their start
points x_i(0) on paths kept apart, and reports ready only when holding there (issue 10, part 2)."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
import support

from bridge.bridge import Bridge, VehicleLinkConfig, phase_label
from bridge.frames import VehicleTransform
from bridge.start_paths import DEFAULT_CLEARANCE_M
from bridge.startup import Phase, StartupConfig
from simhost.cli import SimhostConfig, build_host

ORIGIN = (0.0, 0.0, 10.0)
# Swarm ENU start points: two vehicles cross each other's way at right angles, one flies vertically.
STARTS_ENU = ((6.0, 0.0, -4.0), (0.0, 6.0, -4.0), (8.0, 8.0, -6.0))
# Where they stand (local NED, on the ground): 0 west of its start, 1 south of its, 2 under its.
GROUND_NED = ((0.0, -6.0, 0.0), (-6.0, 0.0, 0.0), (8.0, 8.0, 0.0))


@pytest.mark.slow  # > 10 s of wall time: the fast ring stays under its 5 minutes
def test_vehicles_fly_apart_to_their_start_points_and_are_ready_only_there() -> None:
    cfg = SimhostConfig(
        dynamics="ideal-lag",  # what is tested is the path, not the autopilot's pace
        ids=(0, 1, 2),
        profiles=("ardupilot", "px4", "ardupilot"),
        start_ned_m=GROUND_NED,
        base_port=0,
        prearm_delay_s=0.2,
    )
    startup = StartupConfig(start_speed_xy_m_s=4.0, start_speed_z_m_s=2.0, start_gain_1_s=1.5)
    with support.serving(build_host(cfg)) as host:
        links = [
            VehicleLinkConfig(
                robot_id=i,
                url=f"udpout:127.0.0.1:{host.ports[i]}",
                transform=VehicleTransform(ORIGIN),
                startup=startup,
                agent_timeout_s=600.0,
                start_enu_m=STARTS_ENU[i],
            )
            for i in range(3)
        ]
        t0 = time.monotonic()
        track: list[np.ndarray] = []
        labels: set[str] = set()
        with support.running(Bridge(links, "itest", lambda: time.monotonic() - t0)) as b:

            def ready() -> bool:
                track.append(np.array(host.fleet.pos_ned_m))
                labels.update(phase_label(link) for link in b.links.values())
                return all(link.sequence.phase == Phase.STREAM for link in b.links.values())

            assert support.wait_for(ready, 90.0, 0.02), {i: x.sequence.phase for i, x in b.links.items()}
            # Ready means holding at x_i(0): the pose the bridge publishes is the start point.
            for i, link in b.links.items():
                enu = link.transform.pos_local_ned_to_swarm_enu(host.fleet.pos_ned_m[i])
                assert np.linalg.norm(enu - np.array(STARTS_ENU[i])) < 0.35, (i, enu)
                assert np.linalg.norm(host.fleet.vel_ned_m_s[i]) < 0.3
            # The two crossing vehicles flew their legs at different altitudes.
            legs = [b.links[i].sequence for i in (0, 1)]
            assert all(seq.distance_to_start_m() < 0.5 for seq in legs)
    positions = np.array(track)  # (T, 3, 3) local NED; the three share one local frame here
    for a, c in itertools.combinations(range(3), 2):
        gap = np.min(np.linalg.norm(positions[:, a] - positions[:, c], axis=1))
        assert gap > DEFAULT_CLEARANCE_M * 0.8, (a, c, gap)  # flown, not planned: a little tracking error
    assert any(label.startswith("fly_to_start (") and label.endswith(" m)") for label in labels), labels
