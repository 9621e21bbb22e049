"""The control path under trouble: a frozen controller, and a machine loaded with busy processes.

- stale_commands_applied_after_freeze: the simulator (real time) and the MPC as processes over a
  router, a motion command running; SIGSTOP of the MPC for 3 s (150 states), SIGCONT, 2 s more.
  Counted by the simulator per applied step (`uvla_sim_applied_command_lag_steps`): steps driven
  by a command answering a state more than one step old. Issue 21 measured 167 such commands on
  the old freshness-by-arrival rule. Beside it: the backlog the MPC dropped unanswered and the
  stale answers the simulator rejected (they show the freeze really produced a backlog).
- realtime_late_periods_pct_loaded: a real-time case-study mission (`uvla mission --realtime`)
  with 4 CPU-bound busy processes beside the stack; the simulator's late periods (stepped more
  than `late_tolerance_s` after due, or skipped) over all periods, from its exit summary. Beside
  it, in the same run: whether the mission succeeded, the stale-thrust zeroings, and the same
  mission with the scheduling priority off (the baseline). The load average is printed: the
  machine is shared, so what else ran is part of the figure.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import record
from services.mission.runner import DECISION_PATH, MissionOptions, run_mission
from shared import keys
from shared.bus import ZenohBus
from shared.messages import MotionCmd
from shared.scenario import load_scenario
from tests.support import bus_config, metric_value, start_router, start_service, unique_prefix

BUSY = 4
FREEZE_STATES = 150  # 3 s at 50 Hz


def freeze_figures() -> dict[str, tuple[float, str]]:
    router = start_router()
    prefix = unique_prefix()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            args = ["--set", 'mode="realtime"', "--set", 'scenario="open_water_target"']
            sim = start_service("services.sim", router, prefix, Path(tmp), args=args)
            mpc = start_service("services.mpc", router, prefix, Path(tmp), args=["--set", 'clock="sim"'])
            try:
                with ZenohBus.open(bus_config(router, prefix)) as bus:
                    nav = bus.subscribe(keys.NAV_STATE)
                    thr = bus.subscribe(keys.THRUSTERS_CMD)
                    if thr.wait(20.0) is None:
                        raise RuntimeError("the MPC does not answer")
                    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="high"))
                    first = _wait_seq(nav, lambda s: True, 10.0)
                    _wait_seq(nav, lambda s: s >= first + 15, 10.0)  # 0.3 s into the motion: full thrust
                    at = _wait_seq(nav, lambda s: True, 5.0)
                    os.kill(mpc.proc.pid, signal.SIGSTOP)
                    try:
                        _wait_seq(nav, lambda s: s >= at + FREEZE_STATES, 30.0)
                    finally:
                        os.kill(mpc.proc.pid, signal.SIGCONT)
                    resumed = _wait_seq(nav, lambda s: True, 5.0)
                    _wait_seq(nav, lambda s: s >= resumed + 100, 30.0)
                text, mpc_text = sim.metrics(), mpc.metrics()
            finally:
                mpc.stop()
                sim.stop()
    finally:
        router.stop()
    applied = metric_value(text, "uvla_sim_applied_command_lag_steps_count")
    on_time = metric_value(text, "uvla_sim_applied_command_lag_steps_bucket", le="1.0")
    rejected = metric_value(text, "uvla_sim_commands_rejected_total", reason="stale_state_seq")
    return {
        "stale_commands_applied_after_freeze": (applied - on_time, "count"),
        "stale_answers_rejected_after_freeze": (rejected, "count"),
        "mpc_states_skipped_after_freeze": (metric_value(mpc_text, "uvla_mpc_states_skipped_total"), "count"),
    }


def _wait_seq(inbox, pred, timeout_s: float) -> int:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        s = inbox.wait(0.05)
        if s is not None and pred(s.seq):
            return int(s.seq)
    raise RuntimeError("the simulator stopped publishing states")


def loaded_mission(priority: bool, out_dir: Path) -> dict[str, float]:
    """One real-time case-study mission beside BUSY spinning processes; the sim's period figures."""
    sc = load_scenario("case_study")
    flag = "true" if priority else "false"
    # The control loop (sim, mpc) and the decision path (camera ... planner gateway): all on, or all off.
    extra = {svc: [f"scheduling.raise_priority={flag}"] for svc in ("sim", "mpc", *DECISION_PATH)}
    opts = MissionOptions(
        text=sc.mission, lockstep=False, report_dir=str(out_dir), wall_limit_s=240.0, extra=extra
    )
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(BUSY)]
    load0 = os.getloadavg()[0]
    try:
        with open(os.devnull, "w") as quiet:
            result = run_mission(opts, out=quiet)
        load1 = os.getloadavg()[0]
    finally:
        for p in busy:
            p.kill()
            p.wait(10)
    log = (out_dir / "services.log").read_text(errors="replace")
    m = re.search(r"control periods periods=(\d+) late=(\d+) late_pct=\S+ stale_zeroings=(\d+)", log)
    if m is None:
        raise RuntimeError("the simulator's exit summary is missing from services.log")
    periods, late, zeroings = (int(g) for g in m.groups())
    got = re.search(
        r"sim \| (?:\w+ )?(scheduling priority raised|real-time scheduling not permitted|cannot raise)", log
    )
    what = got.group(1) if got else "priority left normal"
    print(
        f"  priority {'on' if priority else 'off'}: {result.status} ({result.reason}); load average "
        f"{load0:.1f} -> {load1:.1f} (1 min) with {BUSY} busy processes on {os.cpu_count()} CPUs; sim: {what}"
    )
    return {
        "late_pct": 100.0 * late / periods if periods else float("nan"),
        "success": 1.0 if result.status == "success" else 0.0,
        "stale_zeroings": float(zeroings),
        "sim_s": result.sim_s,
    }


def main() -> None:
    figures = freeze_figures()
    with tempfile.TemporaryDirectory() as tmp:
        on = loaded_mission(True, Path(tmp) / "priority")
        off = loaded_mission(False, Path(tmp) / "normal")
    for suffix, r in (("", on), ("_no_priority", off)):
        figures[f"realtime_late_periods_pct_loaded{suffix}"] = (r["late_pct"], "%")
        figures[f"realtime_mission_success_loaded{suffix}"] = (r["success"], "bool")
        figures[f"realtime_stale_zeroings_loaded{suffix}"] = (r["stale_zeroings"], "count")
    record(figures)


if __name__ == "__main__":
    main()
