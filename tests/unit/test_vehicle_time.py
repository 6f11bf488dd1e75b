"""Poses are dated by the vehicle's own time_boot_ms (bridge.vehicle_time), not by when the bridge
got round to the datagram: a busy bridge must not present a stale position as fresh."""

from __future__ import annotations

import pytest

from bridge.vehicle_time import WINDOW_S, VehicleTime


def test_a_datagram_read_late_is_dated_when_the_vehicle_sent_it() -> None:
    clock = VehicleTime()
    offset = 100.0  # the bridge's clock minus the vehicle's
    for k in range(20):  # 20 Hz, read promptly (1 ms latency)
        boot_ms = 50 * k
        assert clock.stamp(boot_ms, offset + boot_ms / 1000 + 0.001) == pytest.approx(offset + boot_ms / 1000 + 0.001)
    # the bridge stalls: the next pose waits 180 ms in the socket before it is read
    assert clock.stamp(1000, offset + 1.0 + 0.180) == pytest.approx(offset + 1.0 + 0.001)


def test_the_stamp_is_never_later_than_processing_and_follows_the_best_latency() -> None:
    clock = VehicleTime()
    assert clock.stamp(0, 10.0) == 10.0
    assert clock.stamp(100, 10.05) == pytest.approx(9.95 + 0.1)  # this one came faster: offset 9.95
    assert clock.stamp(200, 10.30) == pytest.approx(10.15)
    for t_ms, t_local in ((300, 10.301), (400, 10.401)):
        assert clock.stamp(t_ms, t_local) <= t_local


def test_old_latency_samples_expire_so_a_drifting_clock_is_followed() -> None:
    clock = VehicleTime(window_s=2.0)
    clock.stamp(0, 5.0)  # offset 5.0 (the best for now)
    # the vehicle's clock now runs 10 ms ahead of where it was: offset 4.99 ... then back 5.02
    assert clock.stamp(1000, 6.02) == pytest.approx(6.0)  # still the old minimum (5.0)
    assert clock.stamp(3000, 8.02) == pytest.approx(8.02)  # 5.0 left the window: the new one, 5.02


def test_a_vehicle_clock_that_jumps_back_starts_afresh() -> None:
    clock = VehicleTime()
    for k in range(10):
        clock.stamp(60_000 + 50 * k, 100.0 + 0.05 * k)
    # rebooted: time_boot_ms starts near 0 again, with a different offset
    assert clock.stamp(20, 101.0) == pytest.approx(101.0)
    assert clock.resets == 1
    assert clock.stamp(70, 101.06) == pytest.approx(101.05)


def test_bad_window_is_refused() -> None:
    with pytest.raises(ValueError, match="window_s"):
        VehicleTime(0.0)
    assert WINDOW_S > 0


def test_the_bridge_publishes_the_vehicle_dated_instant_on_swarm_time() -> None:
    """With the links on a monotonic clock and swarm time learnt at the barrier (the clocks differ
    by an offset), a pose valid 80 ms before the bridge got to it is stamped 80 ms in the past on
    swarm time, not with the present."""
    import numpy as np

    from bridge.bridge import Bridge
    from swarm.messages import VehiclePose

    local = [100.0]
    swarm_minus_local = -60.0  # swarm time 40 s when the links' clock reads 100 s
    bridge = Bridge([], "demo", lambda: local[0] + swarm_minus_local, None, local_clock=lambda: local[0])
    sent: list[bytes] = []

    class Publisher:
        def put(self, payload: bytes) -> None:
            sent.append(payload)

    bridge._publishers[3] = Publisher()
    local[0] = 100.5  # the loop reaches the datagram now; the vehicle says it was valid at 100.42
    bridge._publish_pose(3, 100.42, np.zeros(3), np.zeros(3))
    pose = VehiclePose.from_bytes(sent[0])
    assert abs(pose.t_send - (100.42 + swarm_minus_local)) < 1e-9, pose.t_send
