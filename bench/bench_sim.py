"""Simulator speed: one 20 ms control step in process, and lockstep through a real Zenoh router.

- sim_step_us_p50: one control period (4 RK4 substeps of 5 ms, collisions, judge) of the pure
  Simulator, median over 3000 steps, on its default (compiled, services/sim/compiled.py) path;
  baselines in the same run: the numpy reference path (`compiled=False`), and that path with the
  matrix-form derivative (`Dynamics.deriv_reference`), reported as speed-up ratios; and the largest
  position difference between the compiled and the reference trajectory over those 3000 steps.
- physics_steps_per_s / sim_rtf_lockstep: control steps per wall second in process, and the
  real-time factor that gives (sim time / wall time) with no bus in the loop.
- sim_lockstep_rtf_zenoh: the sim as a process in lockstep, a stand-in controller in this process
  answering every NavState with a ThrusterCmd over the router; sim time / wall time over 1000 steps.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import median, percentile, record
from services.sim.simulator import Simulator
from shared import keys
from shared.bus import ZenohBus
from shared.clock import perf_ns
from shared.messages import ThrusterCmd
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle
from tests.support import bus_config, start_router, start_service, unique_prefix

FWD = np.array([20.0, 20.0, -20.0, -20.0, 0.0, 0.0, 0.0, 0.0])
PERIOD_S = 0.02


def step_times_us(
    n: int, compiled: bool = True, matrix_form: bool = False, trajectory: list[np.ndarray] | None = None
) -> list[float]:
    sim = Simulator(load_vehicle("bluerov2_heavy"), compiled=compiled)
    if matrix_form:
        sim.dyn.deriv = sim.dyn.deriv_reference  # type: ignore[method-assign]
    sim.reset(load_scenario("pillars_current"))
    out = []
    for k in range(n + 50):
        # Alternate so the vehicle turns and moves rather than sitting against a pillar.
        f = FWD if (k // 100) % 2 == 0 else FWD[[1, 0, 3, 2, 4, 5, 6, 7]] * 0.5
        t0 = perf_ns()
        sim.step(f, PERIOD_S)
        if k >= 50:
            out.append((perf_ns() - t0) / 1e3)
        if trajectory is not None:
            trajectory.append(sim.x[:3].copy())
    return out


def lockstep_zenoh_rtf(steps: int) -> float:
    router = start_router()
    prefix = unique_prefix()
    with tempfile.TemporaryDirectory() as tmp:
        sp = start_service(
            "services.sim",
            router,
            prefix,
            Path(tmp),
            args=["--set", 'mode="lockstep"', "--set", "resend_s=0.5"],
        )
        try:
            with ZenohBus.open(bus_config(router, prefix)) as bus:
                states = bus.subscribe(keys.NAV_STATE)
                cmd = bus.publisher(keys.THRUSTERS_CMD)
                first = states.wait(10.0)
                if first is None:
                    raise RuntimeError("sim did not publish a state")
                k = first.seq
                t0 = time.perf_counter()
                while k < first.seq + steps:
                    cmd.put(ThrusterCmd(forces_n=tuple(FWD), state_seq=k, source="bench"))
                    while True:
                        s = states.wait(5.0)
                        if s is None:
                            raise RuntimeError(f"sim stalled at {k}")
                        if s.seq > k:
                            k = s.seq
                            break
                wall = time.perf_counter() - t0
        finally:
            sp.stop()
            router.stop()
    return steps * PERIOD_S / wall


def main() -> None:
    traj_fast: list[np.ndarray] = []
    traj_ref: list[np.ndarray] = []
    fast = step_times_us(3000, trajectory=traj_fast)
    numpy_ref = step_times_us(3000, compiled=False, trajectory=traj_ref)
    ref = step_times_us(600, compiled=False, matrix_form=True)
    p50 = median(fast)
    steps_per_s = 1e6 / (sum(fast) / len(fast))
    record(
        {
            "sim_step_us_p50": (p50, "us"),
            "sim_step_us_p99": (percentile(fast, 99), "us"),
            "sim_step_us_p50_reference": (median(numpy_ref), "us (numpy path, same run)"),
            "sim_step_speedup_vs_reference": (median(numpy_ref) / p50, "x"),
            "sim_step_speedup_vs_matrix_form": (median(ref) / p50, "x"),
            "sim_step_compiled_max_dev_nm": (
                1e9 * float(np.abs(np.array(traj_fast) - np.array(traj_ref)).max()),
                "nm over 3050 steps, compiled vs reference (bar: 1 nm)",
            ),
            "physics_steps_per_s": (steps_per_s, "steps/s"),
            "sim_rtf_lockstep": (steps_per_s * PERIOD_S, "x real time"),
            "sim_lockstep_rtf_zenoh": (lockstep_zenoh_rtf(1000), "x real time"),
        }
    )


if __name__ == "__main__":
    main()
