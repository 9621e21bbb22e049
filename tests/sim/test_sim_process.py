"""The sim as a real process over a real Zenoh router: lockstep, clock hold, bad input."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from shared import keys
from shared.bus import Inbox, ZenohBus
from shared.keys import Delivery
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


def resends(inbox: Inbox[NavState], seq: int, n: int, timeout_s: float = 10.0) -> list[NavState]:
    """Wait for `n` more copies of state `seq` (the simulator re-sends a waiting state every
    resend_s): proof that time passed without an advance. Returns every state seen meanwhile."""
    seen: list[NavState] = []
    end = time.monotonic() + timeout_s
    while sum(1 for s in seen if s.seq == seq) < n and time.monotonic() < end:
        s = inbox.wait(0.05)
        if s is not None:
            seen.append(s)
    assert sum(1 for s in seen if s.seq == seq) >= n, (
        f"state {seq} not re-sent {n} times within {timeout_s} s"
    )
    return seen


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
            states = bus.subscribe(keys.NAV_STATE, delivery=Delivery.QUEUED)  # every re-send, too
            clocks = bus.subscribe(keys.SIM_CLOCK, delivery=Delivery.QUEUED)
            clock_log: list[SimClock] = []
            bus.on_message(keys.SIM_CLOCK, clock_log.append)
            episodes: list[Episode] = []
            bus.on_message(keys.SIM_EPISODE, episodes.append)
            cmd = bus.publisher(keys.THRUSTERS_CMD)
            hold = bus.publisher(keys.SIM_HOLD)

            s0 = wait_state(states, lambda s: True, 10.0)
            assert s0 is not None and s0.seq == 0  # re-sent until someone answers
            # Unanswered: it must not advance (three re-sends of state 0 and nothing else).
            assert all(s.seq == 0 for s in resends(states, 0, 3))
            # Garbage and a wrong-length command: rejected, no crash, still waiting.
            bus.publish_raw(bus.key(keys.THRUSTERS_CMD), b"\x00\xffnot msgpack")
            cmd.put(ThrusterCmd(forces_n=(1.0, 2.0, 3.0), state_seq=0, source="bad"))
            assert all(s.seq == 0 for s in resends(states, 0, 2))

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
            paused = None
            deadline = time.monotonic() + 5
            while paused is None and time.monotonic() < deadline:
                c = clocks.wait(0.1)
                paused = c if c is not None and c.paused else None
            assert paused is not None and paused.step == k
            cmd.put(ThrusterCmd(forces_n=FWD, state_seq=k, source="test"))
            assert all(s.seq == k for s in resends(states, k, 2))  # held: re-sent, not advanced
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


def test_realtime_process_raises_its_priority_or_says_why_not(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    """The real-time simulator asks for SCHED_FIFO; its threads have what its log says it got."""
    args = ["--set", 'mode="realtime"', "--set", "scheduling.raise_priority=true"]
    sp = start_service("services.sim", router, prefix, tmp_path, args=args)
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            states = bus.subscribe(keys.NAV_STATE)
            assert wait_state(states, lambda s: s.seq >= 5, 10.0) is not None  # running (in run(), raised)
        log = sp.log()
        tids = [int(t) for t in os.listdir(f"/proc/{sp.proc.pid}/task")]
        if '"scheduling priority raised"' in log:
            assert '"policy": "fifo:10"' in log
            assert all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids)
            assert all(os.sched_getparam(t).sched_priority == 10 for t in tids)
        elif "raised the nice value instead" in log:
            assert all(os.getpriority(os.PRIO_PROCESS, t) == -10 for t in tids)
        else:
            assert "cannot raise scheduling priority" in log and "CAP_SYS_NICE" in log
        text = sp.metrics()
        assert metric_value(text, "uvla_sim_periods_total") >= 5
        assert metric_value(text, "uvla_sim_late_periods_total") <= metric_value(
            text, "uvla_sim_periods_total"
        )
    finally:
        assert sp.stop() == 0
    assert '"control periods"' in sp.log()  # the summary at exit: periods, late, stale zeroings
