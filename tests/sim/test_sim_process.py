"""The sim as a real process over a real Zenoh router: lockstep, clock hold, bad input."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from shared import keys
from shared.bus import ZenohBus
from shared.messages import ClockHold, Episode, NavState, SimClock, ThrusterCmd
from tests.support import Router, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration
FWD = (20.0, 20.0, -20.0, -20.0, 0.0, 0.0, 0.0, 0.0)


def wait_state(inbox, pred, timeout_s: float = 5.0) -> NavState | None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        s = inbox.wait(0.05)
        if s is not None and pred(s):
            return s
    return None


def test_lockstep_over_a_real_router(router: Router, prefix: str, tmp_path: Path) -> None:
    sp = start_service(
        "services.sim",
        router,
        prefix,
        tmp_path,
        args=["--set", 'mode="lockstep"', "--set", "resend_s=0.2", "--set", "stall_timeout_s=0.5"],
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            states = bus.subscribe(keys.NAV_STATE)
            clock_log: list[SimClock] = []
            bus.on_message(keys.SIM_CLOCK, clock_log.append)
            episodes: list[Episode] = []
            bus.on_message(keys.SIM_EPISODE, episodes.append)
            cmd = bus.publisher(keys.THRUSTERS_CMD)
            hold = bus.publisher(keys.SIM_HOLD)

            s0 = wait_state(states, lambda s: True, 10.0)
            assert s0 is not None and s0.seq == 0  # re-sent until someone answers
            # Unanswered: it must not advance.
            time.sleep(0.8)
            assert all(s.seq == 0 for s in [states.take()] if s is not None)
            # Garbage and a wrong-length command: rejected, no crash, still waiting.
            bus.publish_raw(bus.key(keys.THRUSTERS_CMD), b"\x00\xffnot msgpack")
            cmd.put(ThrusterCmd(forces_n=(1.0, 2.0, 3.0), state_seq=0, source="bad"))
            assert wait_state(states, lambda s: s.seq > 0, 0.5) is None

            # Answer each state: it advances one step per answer.
            k = 0
            for _ in range(55):
                cmd.put(ThrusterCmd(forces_n=FWD, state_seq=k, source="test"))
                s = wait_state(states, lambda s, k=k: s.seq == k + 1)
                assert s is not None, f"no state {k + 1}"
                k = s.seq
            assert k == 55 and s.velocity_body_mps[0] > 0.05
            assert s.stamp_ns == 55 * 20_000_000

            # Hold: SimClock(paused) and no advance even though the step is answered.
            hold.put(ClockHold(participant="cerebellum", hold=True, reason="test"))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and not any(c.paused for c in clock_log):
                time.sleep(0.02)
            paused = [c for c in clock_log if c.paused]
            assert paused and paused[0].step == k
            cmd.put(ThrusterCmd(forces_n=FWD, state_seq=k, source="test"))
            assert wait_state(states, lambda s, k=k: s.seq > k, 0.8) is None
            hold.put(ClockHold(participant="cerebellum", hold=False))
            s = wait_state(states, lambda s, k=k: s.seq == k + 1)
            assert s is not None
            assert not clock_log[-1].paused
            assert episodes and episodes[-1].scenario == "case_study"  # the periodic update at step 50
            assert episodes[-1].status == "running" and episodes[-1].path_length_m > 0

        text = sp.metrics()
        cmd_key = f"{prefix}/uvla/auv0/thrusters/cmd"
        assert metric_value(text, "uvla_sim_commands_rejected_total", reason="wrong_length") == 1
        assert metric_value(text, "uvla_messages_rejected_total", key=cmd_key) >= 2
        assert metric_value(text, "uvla_sim_stalls_total") >= 1  # the unanswered start
        assert metric_value(text, "uvla_sim_steps_total") == 56
        assert sp.proc.poll() is None
    finally:
        assert sp.stop() == 0
    assert '"stall"' in sp.log()


def lockstep_run(router: Router, tmp_path: Path, steps: int) -> list[NavState]:
    prefix = f"lk{time.monotonic_ns() % 10**9}"
    sp = start_service(
        "services.sim",
        router,
        prefix,
        tmp_path,
        args=["--set", 'mode="lockstep"', "--set", 'scenario="pillars_current"', "--set", "resend_s=0.2"],
    )
    out: list[NavState] = []
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            states = bus.subscribe(keys.NAV_STATE)
            cmd = bus.publisher(keys.THRUSTERS_CMD)
            s = wait_state(states, lambda s: s.seq == 0, 10.0)
            assert s is not None
            out.append(s)
            for k in range(steps):
                # A command that depends on the state, as a controller's would.
                f = tuple(x * (1.0 + 0.5 * s.euler_rad[2]) for x in FWD)
                cmd.put(ThrusterCmd(forces_n=f, state_seq=k, source="test"))
                s = wait_state(states, lambda s, k=k: s.seq == k + 1)
                assert s is not None
                out.append(s)
    finally:
        assert sp.stop() == 0
    return out


def test_lockstep_through_zenoh_is_bit_identical(router: Router, tmp_path: Path) -> None:
    a = lockstep_run(router, tmp_path, 150)
    b = lockstep_run(router, tmp_path, 150)
    assert [x.seq for x in a] == list(range(151))
    assert a == b  # every field of every state, floats compared exactly
    assert a[-1].position_ned_m[1] != 0.0  # the cross-current did act
