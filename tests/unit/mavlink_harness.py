"""A ground station on a virtual clock, bytes in / bytes out, for the MAVLink unit tests (no socket)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.startup import StartupConfig, StartupSequence
from simhost.host import EndpointConfig, MavlinkEndpoint, step_endpoints
from simhost.profiles import make_profile
from simhost.vehicle import Fleet, VehicleParams

DT_S = 0.005


class SimVehicle:
    """One simhost vehicle (fleet of one + endpoint) and a pymavlink peer that talks to it in bytes."""

    def __init__(
        self,
        profile: str,
        prearm_delay_s: float = 1.0,
        signing_key: bytes | None = None,
        telemetry_rate_hz: float = 20.0,
    ) -> None:
        self.fleet = Fleet(np.zeros((1, 3)), VehicleParams.uniform(1, 0.1, 15.0, 20.0))
        self.endpoint = MavlinkEndpoint(
            EndpointConfig(system_id=1, signing_key=signing_key, telemetry_rate_hz=telemetry_rate_hz),
            make_profile(profile, prearm_delay_s),
        )
        self.gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        self.gcs.robust_parsing = True
        self.t = 0.0
        self.received: list[tuple[float, mavlink.MAVLink_message]] = []

    @property
    def profile(self):  # noqa: ANN201 - the concrete profile class
        return self.endpoint.profile

    def send(self, msg: mavlink.MAVLink_message, mav: mavlink.MAVLink | None = None) -> list:
        """Send one message (packed by ``mav``, default our peer) and return what came back at once."""
        mav = mav or self.gcs
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.endpoint.receive(buf, self.t)
        return self._drain()

    def _drain(self) -> list:
        out = []
        for buf in self.endpoint.poll(self.t):
            for m in self.gcs.parse_buffer(buf) or []:
                out.append(m)
                self.received.append((self.t, m))
        return out

    def command(self, command: int, *params: float) -> int | None:
        """COMMAND_LONG -> the MAV_RESULT of its COMMAND_ACK (None if none came back)."""
        padded = list(params) + [0.0] * (7 - len(params))
        replies = self.send(mavlink.MAVLink_command_long_message(1, 1, command, 0, *padded))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK" and m.command == command]
        return acks[-1].result if acks else None

    def velocity(
        self,
        vel_ned_m_s: tuple[float, float, float],
        type_mask: int = 0x0DC7,
        frame: int = mavlink.MAV_FRAME_LOCAL_NED,
    ) -> list:
        return self.send(
            mavlink.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, type_mask, 0, 0, 0, *vel_ned_m_s, 0, 0, 0, 0, 0
            )
        )

    def run(self, duration_s: float, every_s: float | None = None, action=None) -> None:  # noqa: ANN001
        """Advance physics and telemetry by ``duration_s``; call ``action()`` every ``every_s``."""
        next_action = self.t
        end = self.t + duration_s
        while self.t < end - 1e-12:
            if action is not None and every_s is not None and self.t >= next_action - 1e-12:
                action()
                next_action += every_s
            step_endpoints(self.fleet, [self.endpoint], self.t, DT_S)
            self.t += DT_S
            self._drain()

    def texts(self) -> list[str]:
        return [m.text for _, m in self.received if m.get_type() == "STATUSTEXT"]

    def last(self, kind: str) -> mavlink.MAVLink_message | None:
        found = [m for _, m in self.received if m.get_type() == kind]
        return found[-1] if found else None


def pump_startup(
    vehicle: SimVehicle,
    config: StartupConfig,
    duration_s: float,
    agent_vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0),
    drop=None,
    setpoint_rate_hz: float = 20.0,  # noqa: ANN001
    seq: StartupSequence | None = None,
) -> StartupSequence:
    """Run a StartupSequence (new, or ``seq`` continued) on the virtual clock, streaming as the bridge does.

    ``drop(msg) -> bool`` lets a test lose outgoing messages.
    """
    seq = seq or StartupSequence(config)
    period = 1.0 / setpoint_rate_hz
    next_sp = vehicle.t
    end = vehicle.t + duration_s
    while vehicle.t < end:
        out = seq.poll(vehicle.t)
        if seq.streaming and vehicle.t >= next_sp - 1e-12:
            override = seq.velocity_override_ned()
            vel = agent_vel_ned if override is None else tuple(override)
            out.append(
                mavlink.MAVLink_set_position_target_local_ned_message(
                    0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, *vel, 0, 0, 0, 0, 0
                )
            )
            next_sp += period
        for msg in out:
            if drop is not None and drop(msg):
                continue
            for reply in vehicle.send(msg):
                seq.on_message(reply, vehicle.t)
        step_endpoints(vehicle.fleet, [vehicle.endpoint], vehicle.t, DT_S)
        vehicle.t += DT_S
        for reply in vehicle._drain():
            seq.on_message(reply, vehicle.t)
    return seq
