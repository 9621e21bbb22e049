"""The compiled physics step (services/sim/compiled.py) against the numpy reference path.

Tolerance, stated: the trajectory agrees within 1e-9 m (the issue's bar) at every step of an
episode of 3000 steps (60 s) with collisions; measured about 4e-14 m. The compiled step itself is
bit-identical run to run, and the reference path stays selectable (compiled=False, UVLA_SIM_COMPILED=0).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from services.sim.simulator import Simulator
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle
from tests.support import REPO

VP = load_vehicle("bluerov2_heavy")
TOLERANCE_M = 1e-9
AHEAD = np.array([40.0, 40.0, -35.0, -35.0, 0.0, 0.0, 0.0, 0.0])


def drive(scenario: str, compiled: bool, steps: int = 3000) -> tuple[np.ndarray, Simulator]:
    """Ahead, turns and reverse in a pattern that reaches the walls and objects of the scenario."""
    sim = Simulator(VP, compiled=compiled)
    sim.reset(load_scenario(scenario))
    out = []
    for k in range(steps):
        phase = (k // 150) % 4
        f = (
            AHEAD
            if phase == 0
            else AHEAD[[1, 0, 3, 2, 4, 5, 6, 7]] * 0.6
            if phase == 1
            else -0.7 * AHEAD
            if phase == 2
            else np.array([30.0, -30.0, 30.0, -30.0, 5.0, -5.0, 5.0, -5.0])
        )
        st = sim.step(f)
        out.append(
            (*sim.x, st.path_length_m, *st.acceleration_body_mps2, *st.angular_acceleration_body_radps2)
        )
    return np.array(out), sim


def test_the_compiled_path_is_the_one_that_runs() -> None:
    assert Simulator(VP).compiled  # numba is a dependency: a silent fallback would hide a broken build
    assert not Simulator(VP, compiled=False).compiled


@pytest.mark.parametrize(
    "scenario", ["pillars_current", "case_study", "board_letter", "open_water_target", "tunnel"]
)
def test_compiled_step_follows_the_reference_within_1e_9_m(scenario: str) -> None:
    fast, fs = drive(scenario, compiled=True)
    ref, rs = drive(scenario, compiled=False)
    worst_m = float(np.abs(fast[:, :3] - ref[:, :3]).max())
    print(
        f"{scenario}: worst position deviation {worst_m:.2e} m over {len(fast)} steps; "
        f"collisions {fs.world.collisions} / {rs.world.collisions}"
    )
    assert worst_m <= TOLERANCE_M
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-7)  # velocities, forces, path, accelerations
    assert fs.world.collisions == rs.world.collisions
    assert (fs.verdict.status, fs.verdict.reason) == (rs.verdict.status, rs.verdict.reason)


def test_collisions_happen_in_the_compared_runs() -> None:
    _, sim = drive("case_study", compiled=True)
    assert sim.world.collisions >= 1  # the comparison above covers contact handling, not only free motion


def test_compiled_step_is_bit_identical_run_to_run() -> None:
    a, _ = drive("pillars_current", compiled=True, steps=600)
    b, _ = drive("pillars_current", compiled=True, steps=600)
    assert np.array_equal(a, b)


def test_bad_commands_are_refused_on_the_compiled_path() -> None:
    sim = Simulator(VP)
    sim.reset(load_scenario("case_study"))
    with pytest.raises(ValueError):
        sim.step(np.full(8, np.nan))
    with pytest.raises(ValueError):
        sim.step(np.zeros(7))


def test_the_switch_selects_the_reference_path_and_says_so() -> None:
    code = (
        "import logging, sys; logging.basicConfig(stream=sys.stdout, level=logging.INFO, format='%(message)s');"
        "from services.sim.simulator import Simulator; from shared.vehicle import load_vehicle;"
        "print('compiled', Simulator(load_vehicle('bluerov2_heavy')).compiled)"
    )
    env = {**os.environ, "UVLA_SIM_COMPILED": "0"}
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert "physics step: reference (numpy) path" in out.stdout
    assert "compiled False" in out.stdout
