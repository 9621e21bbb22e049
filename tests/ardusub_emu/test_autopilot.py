"""The emulated ArduSub (pure): identity, modes, arming, MANUAL_CONTROL ranges, pilot failsafe, telemetry."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from services.ardusub_emu.autopilot import ArduSubEmulator, AutopilotSettings
from shared import ardusub
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle

MS = 1_000_000


def emu(**kw: Any) -> ArduSubEmulator:
    return ArduSubEmulator(AutopilotSettings(**kw), load_vehicle(), load_scenario("case_study"), None)


def cmd(command: int, *params: float) -> Any:
    p = (list(params) + [0.0] * 7)[:7]
    return mavlink.MAVLink_command_long_message(1, 1, command, 0, *p)


def acks(out: list[Any]) -> list[tuple[int, int]]:
    return [(m.command, m.result) for m in out if m.get_type() == "COMMAND_ACK"]


def manual(x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> Any:
    return mavlink.MAVLink_manual_control_message(1, x, y, z, r, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


def arm(e: ArduSubEmulator, mode: str = "ALT_HOLD", t: int = 0) -> None:
    e.handle(
        cmd(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ardusub.MODES[mode]), t
    )
    assert acks(e.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), t)) == [
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_ACCEPTED)
    ]


def test_heartbeat_is_a_submarine_in_manual_disarmed() -> None:
    hb = emu().heartbeat()
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == ardusub.MODES["MANUAL"] and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def test_arming_refused_with_a_reason_and_acked_failed() -> None:
    e = emu(refuse_arming="Leak sensor not configured")
    out = e.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0)
    assert acks(out) == [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_FAILED)]
    assert any(m.get_type() == "STATUSTEXT" and "PreArm" in m.text for m in out)
    assert not e.armed


def test_failsafe_reports_critical_and_refuses_arming() -> None:
    e = emu(failsafe="leak")
    assert e.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
    assert any("Leak" in m.text for m in e.take_out() + e.advance(0) if m.get_type() == "STATUSTEXT")
    assert acks(e.handle(cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0))[0][1] == mavlink.MAV_RESULT_FAILED


def test_modes_needing_a_position_are_refused_without_one_and_unknown_modes_fail() -> None:
    e = emu(position_source=False)
    flag = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert (
        acks(e.handle(cmd(mavlink.MAV_CMD_DO_SET_MODE, flag, ardusub.MODES["GUIDED"]), 0))[0][1]
        == mavlink.MAV_RESULT_FAILED
    )
    assert acks(e.handle(cmd(mavlink.MAV_CMD_DO_SET_MODE, flag, 42), 0))[0][1] == mavlink.MAV_RESULT_FAILED
    assert (
        acks(e.handle(cmd(mavlink.MAV_CMD_DO_SET_MODE, flag, ardusub.MODES["ALT_HOLD"]), 0))[0][1]
        == mavlink.MAV_RESULT_ACCEPTED
    )
    assert e.heartbeat().custom_mode == ardusub.MODES["ALT_HOLD"]
    assert acks(e.handle(cmd(12345), 0))[0][1] == mavlink.MAV_RESULT_UNSUPPORTED


def test_z_range_500_is_neutral_and_out_of_range_is_clipped() -> None:
    e = emu()
    arm(e, "MANUAL")
    e.handle(manual(z=500), 0)
    e.advance(20 * MS)
    assert e.applied[2] == 0.0
    e.handle(manual(z=1000), 20 * MS)
    e.advance(40 * MS)
    assert e.applied[2] == pytest.approx(-1.0)  # full up = -Z (FRD)
    e.handle(manual(x=5000, z=-3), 40 * MS)
    assert (e.pilot.x, e.pilot.z) == (1000, 0) and e.clipped_inputs == 1


def test_forward_input_moves_the_vehicle_forward_in_alt_hold_at_constant_depth() -> None:
    e = emu()
    arm(e)
    z0 = e.state.position_m[2]
    t = 0
    for _ in range(150):  # 3 s
        t += 20 * MS
        e.handle(manual(x=400), t)
        e.advance(t)
    assert e.state.velocity_body_mps[0] > 0.2
    assert abs(e.state.position_m[2] - z0) < 0.05


def test_pilot_input_timeout_neutralises_after_the_timeout() -> None:
    e = emu(pilot_timeout_s=0.5)
    arm(e, "MANUAL")
    e.handle(manual(x=500), 0)
    out: list[Any] = []
    t = 0
    while t < 400 * MS:
        t += 20 * MS
        out += e.advance(t)
    assert e.applied[0] > 0 and not e.pilot_failsafe
    while t < 600 * MS:
        t += 20 * MS
        out += e.advance(t)
    assert e.pilot_failsafe and e.applied[0] == 0.0
    assert any(m.get_type() == "STATUSTEXT" and m.text == "Lost manual control" for m in out)
    assert e.heartbeat().system_status == mavlink.MAV_STATE_CRITICAL
    e.handle(manual(), t)
    assert not e.pilot_failsafe


def test_telemetry_follows_requested_intervals() -> None:
    e = emu()
    ok = e.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 20_000), 0)
    assert acks(ok)[0][1] == mavlink.MAV_RESULT_ACCEPTED
    bad = e.handle(cmd(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 20_000), 0)
    assert acks(bad)[0][1] == mavlink.MAV_RESULT_DENIED
    names: list[str] = []
    for t in range(0, 1_000 * MS, 5 * MS):
        names += [m.get_type() for m in e.advance(t)]
    assert 45 <= names.count("ATTITUDE") <= 51  # 50 Hz
    assert 3 <= names.count("LOCAL_POSITION_NED") <= 5  # the 4 Hz default
    assert names.count("HEARTBEAT") == 1
