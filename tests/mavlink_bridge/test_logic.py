"""The bridge's pure parts: which command counts, forces -> MANUAL_CONTROL, the output policy, nav."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from services.ardusub_emu.autopilot import ArduSubEmulator, AutopilotSettings
from services.mavlink_bridge.nav import NavEstimator, NavSettings
from services.mavlink_bridge.pilot import (
    NEUTRAL,
    CommandGate,
    ManualControl,
    Mapper,
    MappingSettings,
    OutputPolicy,
)
from services.mavlink_bridge.vehicle import Commands, Preflight, VehicleMonitor
from shared import ardusub
from shared.messages import ThrusterCmd
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle

MS = 1_000_000
V = load_vehicle()


def cmd(seq: int, f: float = 10.0) -> ThrusterCmd:
    return ThrusterCmd(forces_n=(f, f, -f, -f, 0.0, 0.0, 0.0, 0.0), state_seq=seq, source="test")


def test_only_commands_answering_the_current_or_previous_state_count() -> None:
    g = CommandGate(V)
    assert g.accept(cmd(10), 10) is not None and g.accept(cmd(9), 10) is not None
    assert g.accept(cmd(8), 10) is None and g.accept(cmd(-1), 10) is None and g.accept(cmd(11), 10) is None
    assert g.stale == 3


def test_forces_are_clipped_to_the_vehicle_file_and_counted() -> None:
    g = CommandGate(V)
    f = g.accept(ThrusterCmd(forces_n=(100.0, -100.0, 0, 0, 0, 0, 0, 0), state_seq=1), 1)
    assert f is not None and f[0] == V.thrust_max_n and f[1] == V.thrust_min_n and g.clipped == 1
    assert g.accept(ThrusterCmd(forces_n=(1.0,) * 3, state_seq=1), 1) is None and g.refused == 1


def test_surge_maps_to_x_by_the_frames_largest_force_and_z_stays_neutral_in_alt_hold() -> None:
    m = Mapper(V, MappingSettings(joystick_gain=1.0))
    lim = ardusub.axis_limits(V)
    f = np.linalg.pinv(V.allocation_matrix()) @ np.array([lim.surge_n / 2, 0, 0, 0, 0, 0])
    mc = m.to_manual_control(f, "ALT_HOLD", 0.0)
    assert (mc.x, mc.y, mc.z, mc.r) == (500, 0, 500, 0)
    half_gain = Mapper(V, MappingSettings(joystick_gain=0.5)).to_manual_control(f, "ALT_HOLD", 0.0)
    assert half_gain.x == 1000  # the joystick gain scales ArduSub's input: send twice as much


def test_manual_mode_z_is_0_to_1000_with_500_neutral() -> None:
    m = Mapper(V, MappingSettings())
    lim = ardusub.axis_limits(V)
    b_pinv = np.linalg.pinv(V.allocation_matrix())
    up = m.to_manual_control(b_pinv @ np.array([0, 0, -lim.heave_n, 0, 0, 0]), "MANUAL", 0.0)  # -Z is up
    down = m.to_manual_control(b_pinv @ np.array([0, 0, 2 * lim.heave_n, 0, 0, 0]), "MANUAL", 0.0)
    assert up.z == 1000 and down.z == 0 and m.saturated == 1


def test_yaw_torque_becomes_the_rate_target_that_gives_it_in_the_emulated_rate_loop() -> None:
    """Bridge and emulator agree: the torque the bridge asks for is what ArduSub's rate loop applies."""
    m = Mapper(V, MappingSettings(joystick_gain=1.0, yaw_rate_p=1.0))
    lim = ardusub.axis_limits(V)
    want = 0.3 * lim.yaw_nm
    f = np.linalg.pinv(V.allocation_matrix()) @ np.array([0, 0, 0, 0, 0, want])
    mc = m.to_manual_control(f, "ALT_HOLD", 0.4)
    e = ArduSubEmulator(
        AutopilotSettings(joystick_gain=1.0, yaw_rate_p=1.0), V, load_scenario("case_study"), None
    )
    out = e._yaw_output(mc.r / 1000.0, 0.4, 0)
    assert out * lim.yaw_nm == pytest.approx(want, rel=0.02)


def test_output_policy_neutral_burst_then_silence_after_the_timeout() -> None:
    p = OutputPolicy(input_timeout_s=0.2, neutral_burst=3)
    assert p.tick(0) is None  # nothing before any command
    p.on_command(ManualControl(x=300), 0)
    assert p.tick(100 * MS) == ManualControl(x=300)
    assert p.tick(100 * MS, alive=False) == NEUTRAL  # the stack is alive with nothing to do
    assert p.tick(200 * MS) == ManualControl(x=300)
    got = [p.tick(t * MS) for t in (220, 240, 260, 280, 300)]
    assert got == [NEUTRAL, NEUTRAL, NEUTRAL, None, None] and p.state == "off"
    p.on_command(ManualControl(y=10), 400 * MS)
    assert p.tick(400 * MS) == ManualControl(y=10)


def test_nav_state_from_telemetry_frames_and_pressure_depth() -> None:
    n = NavEstimator(NavSettings())
    yaw = math.pi / 2
    assert n.update(mavlink.MAVLink_attitude_message(0, 0.0, 0.0, yaw, 0.0, 0.0, 0.1), 1) is None
    press = ardusub.pressure_at_depth_hpa(2.0, ardusub.SURFACE_PRESSURE_HPA, 1000.0)
    n.update(mavlink.MAVLink_scaled_pressure2_message(0, press, 0.0, 1500, 0), 2)
    s0 = n.update(mavlink.MAVLink_local_position_ned_message(0, 1.0, 2.0, 1.9, 0.0, 0.5, 0.0), 3)
    assert s0 is not None and s0.seq == 0 and s0.depth_m == pytest.approx(2.0, abs=1e-3)
    # Moving east (NED y) while facing east is surge (body u).
    assert s0.velocity_body_mps[0] == pytest.approx(0.5) and abs(s0.velocity_body_mps[1]) < 1e-9
    s1 = n.update(mavlink.MAVLink_local_position_ned_message(20, 1.0, 2.01, 1.9, 0.0, 0.6, 0.0), 4)
    assert s1 is not None and s1.seq == 1 and s1.acceleration_body_mps2[0] == pytest.approx(5.0)
    assert n.update(mavlink.MAVLink_local_position_ned_message(40, float("nan"), 0, 0, 0, 0, 0), 5) is None
    assert n.rejected == 1


def _hb(mode: str, armed: bool = False, status: int = mavlink.MAV_STATE_STANDBY) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    m = mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, ardusub.MODES[mode], status, 3
    )
    m._header = mavlink.MAVLink_header(m.id, srcSystem=1, srcComponent=1)
    return m


def test_preflight_sets_the_mode_arms_on_mission_and_reports_a_refusal() -> None:
    v = VehicleMonitor()
    assert v.accepts(_hb("MANUAL"))
    v.update(_hb("MANUAL"), 0)
    c = Commands()
    p = Preflight("ALT_HOLD", set_mode=True, arm="on_mission")
    assert p.step(v, c, 0) == []  # no mission yet
    p.start()
    out = p.step(v, c, 0)
    assert out[0].command == mavlink.MAV_CMD_DO_SET_MODE and out[0].param2 == ardusub.MODES["ALT_HOLD"]
    r = c.on_ack(
        mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
    )
    assert r is not None and r.ok
    v.update(_hb("ALT_HOLD"), 1)
    out = p.step(v, c, 1)
    assert out[0].command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM and out[0].param1 == 1.0
    r = c.on_ack(
        mavlink.MAVLink_command_ack_message(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_FAILED)
    )
    assert r is not None
    p.on_result(r)
    assert p.state == "failed" and p.arming_refused and "refused: FAILED" in p.error


def test_preflight_never_arms_with_arm_never_and_refuses_on_a_failsafe() -> None:
    v = VehicleMonitor()
    v.accepts(_hb("ALT_HOLD"))
    v.update(_hb("ALT_HOLD"), 0)
    p = Preflight("ALT_HOLD", set_mode=True, arm="never")
    p.start()
    assert p.step(v, Commands(), 0) == [] and p.state == "failed" and 'arm = "never"' in p.error
    v.update(_hb("ALT_HOLD", status=mavlink.MAV_STATE_CRITICAL), 1)
    v.update(mavlink.MAVLink_statustext_message(2, b"Leak Detected", 0, 0), 1)
    assert v.failsafes() == ["leak"]
    p.start()
    p.step(v, Commands(), 1)
    assert p.state == "failed" and "failsafe (leak)" in p.error


def test_a_command_without_ack_times_out_after_its_retries() -> None:
    v = VehicleMonitor(target_system=1)
    c = Commands(timeout_s=0.1, retries=1)
    c.command(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", 0)
    resend, expired = c.poll(v, 150 * MS)
    assert len(resend) == 1 and not expired
    resend, expired = c.poll(v, 300 * MS)
    assert (
        not resend
        and expired[0].error() == "MAV_CMD_COMPONENT_ARM_DISARM (arm): no COMMAND_ACK from the vehicle"
    )
