"""Collisions, currents, determinism and the episode judge of the pure simulator."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.sim.simulator import Simulator
from services.sim.world import GaussMarkovCurrent
from shared.scenario import builtin_scenarios, load_scenario
from shared.vehicle import load_vehicle

VP = load_vehicle("bluerov2_heavy")
B_PINV = np.linalg.pinv(VP.allocation_matrix())
FULL_AHEAD = np.array([51.5, 51.5, -40.2, -40.2, 0, 0, 0, 0])


def run(scenario: str, forces: np.ndarray, steps: int, seed: int | None = None) -> np.ndarray:
    sim = Simulator(VP)
    sim.reset(load_scenario(scenario), seed)
    out = []
    for _ in range(steps):
        sim.step(forces)
        out.append(sim.x.copy())
    return np.array(out)


def test_full_thrust_into_a_pillar_never_gets_inside() -> None:
    sim = Simulator(VP)
    scen = load_scenario("case_study")
    sim.reset(scen)
    middle = scen.object("middle_pillar")
    dists = []
    for _ in range(600):  # 12 s at full thrust; the middle pillar is dead ahead
        st = sim.step(FULL_AHEAD)
        dists.append(middle.distance_m(st.position_m[0], st.position_m[1]) - sim.radius_m)
        assert dists[-1] >= -1e-6
    assert min(dists) == pytest.approx(0.0, abs=1e-6)  # it did reach the pillar
    assert sim.world.collisions >= 1
    assert sim.verdict.status == "failure" and "middle_pillar" in sim.verdict.reason


def test_collisions_count_contacts_not_substeps() -> None:
    sim = Simulator(VP)
    sim.reset(load_scenario("case_study"))
    f = B_PINV @ np.array([40.0, 0, 0, 0, 0, 0])
    for _ in range(500):  # pushes against the middle pillar for seconds: still one contact
        sim.step(f)
    assert sim.world.collisions == 1
    for _ in range(200):  # back off, then hit it again
        sim.step(-f)
    for _ in range(400):
        sim.step(f)
    assert sim.world.collisions == 2


@pytest.mark.parametrize("scenario", ["tunnel", "letter_choice", "board_letter"])
def test_walls_and_boards_stop_the_vehicle(scenario: str) -> None:
    sim = Simulator(VP)
    scen = load_scenario(scenario)
    sim.reset(scen)
    f = B_PINV @ np.array([80.0, 0, 0, 0, 0, 0])
    for _ in range(800):
        st = sim.step(f)
        x, y, z = st.position_m
        assert scen.tank.wall_distance_m(x, y) - sim.radius_m >= -1e-6
        for o in scen.objects:
            if o.kind in ("wall", "board"):
                assert o.distance_m(x, y) - sim.radius_m >= -1e-6 or not sim.world._vertical_overlap(o, z)
    assert sim.world.collisions >= 1


def test_floor_and_surface_bound_the_vehicle() -> None:
    sim = Simulator(VP, autopilot=False)
    scen = load_scenario("case_study")
    sim.reset(scen)
    down = B_PINV @ np.array([0, 0, 60.0, 0, 0, 0])  # pure heave force, +z is down
    for _ in range(500):
        st = sim.step(down)
        assert st.position_m[2] + sim.half_height_m <= scen.tank.floor_depth_m + 1e-6
    assert "floor" in sim.world.in_contact and sim.world.collisions == 1
    up = -down
    for _ in range(500):
        st = sim.step(up)
        assert st.position_m[2] >= -1e-9
    assert st.position_m[2] == pytest.approx(0.0, abs=1e-6)
    assert sim.world.collisions == 1  # reaching the surface is not a crash


def test_same_seed_bit_identical_and_seed_matters_with_turbulence() -> None:
    a = run("pillars_current", FULL_AHEAD * 0.3, 300)
    b = run("pillars_current", FULL_AHEAD * 0.3, 300)
    assert a.tobytes() == b.tobytes()
    c = run("pillars_current", FULL_AHEAD * 0.3, 300, seed=8)
    assert not np.array_equal(a, c)
    # Without turbulence the seed changes nothing.
    d = run("case_study", FULL_AHEAD * 0.3, 100, seed=1)
    e = run("case_study", FULL_AHEAD * 0.3, 100, seed=2)
    assert d.tobytes() == e.tobytes()


def test_gauss_markov_statistics() -> None:
    gm = GaussMarkovCurrent((0.1, 0.0, 0.0), 0.05, 2.0, seed=4)
    xs = np.array([gm.advance(0.02)[:2] for _ in range(100_000)])
    assert xs[:, 0].mean() == pytest.approx(0.1, abs=0.01)
    assert xs.std(axis=0) == pytest.approx([0.05, 0.05], rel=0.15)
    # Correlation time: lag-tau autocorrelation ~ e^-1.
    lag = int(2.0 / 0.02)
    y = xs[:, 1] - xs[:, 1].mean()
    rho = float(np.dot(y[:-lag], y[lag:]) / np.dot(y, y))
    assert rho == pytest.approx(np.exp(-1), abs=0.12)


def test_reach_success_and_time_limit() -> None:
    scen = load_scenario("open_water_target")
    sim = Simulator(VP)
    sim.reset(scen)
    buoy = scen.object("buoy")
    # Point straight at the buoy, then drive.
    sim.x[3:7] = _yaw_quat(np.arctan2(buoy.position_m[1], buoy.position_m[0]))
    f = B_PINV @ np.array([40.0, 0, 0, 0, 0, 0])
    for _ in range(1500):
        st = sim.step(f)
        if sim.verdict.status != "running":
            break
    assert sim.verdict.status == "success", sim.verdict
    assert sim.verdict.distance_to_goal_m <= scen.success.goal_radius_m
    assert st.path_length_m > 3.0
    short = dataclasses.replace(scen, success=dataclasses.replace(scen.success, time_limit_s=1.0))
    sim.reset(short)
    for _ in range(60):
        sim.step(np.zeros(8))
    assert sim.verdict.status == "failure" and "time limit" in sim.verdict.reason


def test_avoid_clearance_fails_before_contact() -> None:
    scen = load_scenario("obstacle_target")
    sim = Simulator(VP, radius_m=0.1)  # a small hull so clearance trips before contact
    sim.reset(scen)
    f = B_PINV @ np.array([40.0, 0, 0, 0, 0, 0])
    for _ in range(800):
        sim.step(f)
        if sim.verdict.status != "running":
            break
    assert sim.verdict.status == "failure"
    assert "obstacle" in sim.verdict.reason and "clearance" in sim.verdict.reason
    assert sim.world.collisions == 0


@pytest.mark.parametrize(
    ("answer", "move", "status"),
    [("K", True, "success"), (" k ", True, "success"), ("R", True, "failure"), ("K", False, "failure")],
)
def test_identify_judged_from_the_declared_answer(answer: str, move: bool, status: str) -> None:
    scen = load_scenario("board_letter")
    sim = Simulator(VP)
    sim.reset(scen)
    f = B_PINV @ np.array([30.0, 0, 0, 0, 0, 0]) if move else np.zeros(8)
    for _ in range(1000):
        sim.step(f)
        d = sim.verdict.distance_to_goal_m
        if move and d is not None and d < 1.0:
            break
    assert sim.verdict.status == "running"  # being close is not enough for identify
    sim.declare(True, answer)
    sim.step(np.zeros(8))
    assert sim.verdict.status == status, sim.verdict


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_builtin_scenario_starts_clear_and_runs(name: str) -> None:
    scen = load_scenario(name)
    sim = Simulator(VP)
    sim.reset(scen)
    assert sim.world.contacts(sim.x[:3]) == []
    assert (
        scen.goal_distance_m(*scen.start.position_m) is None
        or scen.goal_distance_m(*scen.start.position_m) < 7.0
    )
    for _ in range(50):
        sim.step(np.zeros(8))
    assert sim.verdict.status == "running"


def _yaw_quat(yaw: float) -> np.ndarray:
    from services.sim.dynamics import euler_to_quat

    return euler_to_quat(0.0, 0.0, float(yaw))
