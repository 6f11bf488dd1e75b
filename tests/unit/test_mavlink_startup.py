"""The bridge's start-up sequence against the simhost profiles, bytes in / bytes out, virtual clock."""

from __future__ import annotations

from mavlink_harness import SimVehicle, pump_startup
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bridge.startup import Phase, StartupConfig, StartupSequence

CFG = StartupConfig(takeoff_alt_m=5.0)


def results(seq: StartupSequence, command: int) -> list[int]:
    return [e.result for e in seq.events if e.command == command and e.result is not None]


def test_ardupilot_full_sequence() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    seq = pump_startup(v, CFG, 8.0, agent_vel_ned=(1.0, 0.0, 0.0))
    assert seq.phase == Phase.STREAM
    phases = [e.text for e in seq.events if e.text.startswith("->")]
    assert phases == ["-> request_rates", "-> set_mode", "-> arm", "-> takeoff", "-> stream"]
    for command in (
        mavlink.MAV_CMD_DO_SET_MODE,
        mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
        mavlink.MAV_CMD_NAV_TAKEOFF,
    ):
        assert results(seq, command) == [mavlink.MAV_RESULT_ACCEPTED]
    assert v.profile.mode_name() == "GUIDED" and v.profile.armed
    assert v.fleet.vel_ned_m_s[0, 0] > 0.9  # the agent's velocity is flown once streaming


def test_ardupilot_arm_retried_while_refused() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=4.0)
    seq = pump_startup(v, CFG, 12.0)
    arm = results(seq, mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert arm[-1] == mavlink.MAV_RESULT_ACCEPTED
    assert arm.count(mavlink.MAV_RESULT_FAILED) >= 2
    assert any("PreArm" in e.text for e in seq.events)  # the autopilot's reason is logged
    assert seq.phase == Phase.STREAM


def test_px4_full_sequence() -> None:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    seq = pump_startup(v, CFG, 10.0, agent_vel_ned=(0.0, 1.0, 0.0))
    assert seq.phase == Phase.STREAM
    phases = [e.text for e in seq.events if e.text.startswith("->")]
    assert phases == ["-> request_rates", "-> prestream", "-> set_mode", "-> arm", "-> climb", "-> stream"]
    assert results(seq, mavlink.MAV_CMD_DO_SET_MODE) == [mavlink.MAV_RESULT_ACCEPTED]
    assert -v.fleet.pos_ned_m[0, 2] > 4.5
    assert v.fleet.vel_ned_m_s[0, 1] > 0.9


def test_px4_offboard_refused_without_prestream_then_retried() -> None:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    # Lose the first 0.8 s of setpoints: the first OFFBOARD request finds no signal.
    seq = pump_startup(
        v,
        StartupConfig(takeoff_alt_m=3.0, prestream_s=0.5),
        10.0,
        drop=lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and v.t < 1.2,
    )
    modes = results(seq, mavlink.MAV_CMD_DO_SET_MODE)
    assert modes[0] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and modes[-1] == mavlink.MAV_RESULT_ACCEPTED
    assert seq.phase == Phase.STREAM


def test_lost_command_is_resent_with_confirmation() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    lost = []

    def drop(msg: mavlink.MAVLink_message) -> bool:
        if (
            msg.get_type() == "COMMAND_LONG"
            and msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
            and not lost
        ):
            lost.append(msg)
            return True
        return False

    seq = pump_startup(v, CFG, 8.0, drop=drop)
    assert lost and seq.phase == Phase.STREAM
    assert any("resending (confirmation 1)" in e.text for e in seq.events)


def test_px4_failsafe_hold_is_recovered() -> None:
    v = SimVehicle("px4", prearm_delay_s=0.0)
    seq = pump_startup(v, CFG, 10.0)
    assert seq.phase == Phase.STREAM
    # Starve the vehicle of setpoints for 1.5 s: PX4 holds; the sequence notices and re-enters OFFBOARD.
    t_cut = v.t
    pump_startup(
        v,
        CFG,
        6.0,
        seq=seq,
        drop=lambda m: m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and v.t < t_cut + 1.5,
    )
    assert any("left the control mode" in e.text for e in seq.events)
    assert seq.phase == Phase.STREAM and v.profile.mode_name() == "OFFBOARD"


def test_resume_after_reset_skips_what_is_done() -> None:
    v = SimVehicle("ardupilot", prearm_delay_s=0.0)
    seq = pump_startup(v, CFG, 8.0)
    n_commands = len([e for e in seq.events if e.command is not None])
    seq.reset(v.t, "test: vehicle was silent")
    pump_startup(v, CFG, 4.0, seq=seq)
    assert seq.phase == Phase.STREAM
    later = [e for e in seq.events if e.command is not None][n_commands:]
    # Only the message rates are asked again: mode, arming and take-off are already true.
    assert {e.command for e in later} == {mavlink.MAV_CMD_SET_MESSAGE_INTERVAL}
