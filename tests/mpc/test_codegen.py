"""The MPC's generated solver (services/mpc/codegen.py) against the CasADi plugin, and the fallback.

Tolerance, stated: the same problem solved by the generated C and by the plugin gives the same
plan to 1e-9 N (measured: identical, 0.0) over a whole command from rest, warm starts included.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.mpc import codegen
from services.mpc.controller import ControllerSettings, MotionController
from services.sim.simulator import Simulator
from shared.messages import MotionCmd
from shared.scenario import load_scenario
from shared.vehicle import VehicleParams, load_vehicle


@pytest.fixture(scope="module")
def vehicle() -> VehicleParams:
    return load_vehicle()


def plans(vehicle: VehicleParams, compiled: bool, steps: int = 80) -> np.ndarray:
    """Forces of a forward-medium command from rest, closed loop on the simulator."""
    ctrl = MotionController(vehicle, ControllerSettings())
    assert ctrl.mpc is not None
    if compiled:
        if not ctrl.mpc.compiled:  # `make setup` builds it; build it here when it is not (slow, once)
            codegen.build(ctrl.mpc._solver, ctrl.mpc.codegen_key)
            ctrl = MotionController(vehicle, ControllerSettings())
            assert ctrl.mpc is not None
        assert ctrl.mpc.compiled
    else:
        ctrl.mpc._compiled = None
    sim = Simulator(vehicle)
    st = sim.reset(load_scenario("open_water_target"))
    ctrl.command(MotionCmd(cmd_id=1, direction="forward", velocity="medium"))
    out = []
    for _ in range(steps):
        o = ctrl.step(st.nav_state(sim.time_ns))
        assert o.solver_ok
        out.append(o.forces_n)
        st = sim.step(np.asarray(o.forces_n))
    return np.array(out)


def test_generated_solver_gives_the_plugins_plan(vehicle: VehicleParams) -> None:
    fast = plans(vehicle, compiled=True)
    ref = plans(vehicle, compiled=False)
    print(f"generated vs plugin: worst force difference {np.abs(fast - ref).max():.2e} N")
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-9)
    assert np.abs(ref).max() > 1.0  # the command did drive the thrusters


def test_a_problem_not_built_runs_on_the_plugin(
    vehicle: VehicleParams, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("UVLA_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("UVLA_MPC_CODEGEN", "0")
    ctrl = MotionController(vehicle, ControllerSettings())
    assert ctrl.mpc is not None and not ctrl.mpc.compiled
    monkeypatch.delenv("UVLA_MPC_CODEGEN")
    assert codegen.compiled_solver(ctrl.mpc._solver, ctrl.mpc.codegen_key, build_missing=False) is None
    assert not list(tmp_path.rglob("*.so"))


def test_non_finite_result_of_the_generated_solver_is_a_failure(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle, ControllerSettings())
    assert ctrl.mpc is not None
    if not ctrl.mpc.compiled:
        pytest.skip("generated solver not built (covered by the test above, which builds it)")
    x0 = np.zeros(6)
    ref = np.zeros((ctrl.mpc.n + 1, 6))
    res = ctrl.mpc.solve(x0, ref, np.full(6, np.nan), 1e-4, 1e-4, ctrl.drag.nominal)
    assert not res.ok and np.all(np.isfinite(res.tau))
