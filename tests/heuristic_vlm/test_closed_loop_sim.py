"""The embedded model in closed loop with the real simulator and MPC controller, in one process.

Each step: render (camera renderer) -> enhance -> JPEG -> VLM client -> HTTP API (WSGI transport) ->
rule-based policy -> decision -> MotionController runs it to done on the Simulator -> next frame.
The simulator's judge decides success (reach within 0.8 m, middle pillar clearance, collisions).
"""

from __future__ import annotations

import cv2
import httpx
import numpy as np
import pytest

from services.camera.render import Renderer, RenderParams
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm.app import App
from services.mpc.controller import MotionController
from services.sim.simulator import SimState, Simulator
from shared.messages import MotionCmd, NavState, SubTask
from shared.scenario import load_scenario
from shared.vehicle import load_vehicle
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig


def _nav(sim: Simulator, st: SimState) -> NavState:
    return NavState(
        stamp_ns=sim.time_ns,
        seq=st.step,
        position_ned_m=st.position_m,
        euler_rad=st.euler_rad,
        velocity_body_mps=st.velocity_body_mps,
        angular_velocity_body_radps=st.angular_velocity_body_radps,
        acceleration_body_mps2=st.acceleration_body_mps2,
        angular_acceleration_body_radps2=st.angular_acceleration_body_radps2,
        depth_m=st.position_m[2],
    )


def run_episode(
    scenario: str, mode: str, ntu: float = -1.0, max_decisions: int = 60
) -> tuple[str, str, list[str]]:
    sc = load_scenario(scenario)
    vehicle = load_vehicle("bluerov2_heavy")
    sim = Simulator(vehicle)
    st = sim.reset(sc)
    ctl = MotionController(vehicle)
    rend = Renderer(sc, RenderParams(width=320, height=240, turbidity_ntu=ntu))

    def frame() -> bytes:
        img = enhance(rend.render(st.position_m, st.euler_rad, st.step), DEFAULT_STAGES, PipelineParams())
        return bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())

    log: list[str] = []
    with VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=App()), env={}) as client:
        plan: list[SubTask] = []
        if mode == "dbm":
            plan = list(Planner(client).plan(sc.mission, frame(), "")[0].sub_tasks)
        ex = Executor(client, mode)  # type: ignore[arg-type]
        idx = 0
        for k in range(max_decisions):
            d, _ = ex.decide(
                sc.mission, plan[idx] if plan else None, idx, plan, log[-5:], "depth 1.50 m", frame()
            )
            log.append(f"{d.decision} {d.velocity}: {d.reasoning}")
            if d.mission_done:
                sim.declare(True, d.answer)
            if plan and d.sub_task_done and idx < len(plan) - 1:
                idx += 1
            ctl.command(MotionCmd(cmd_id=k + 1, direction=d.decision, velocity=d.velocity))
            for i in range(150):
                out = ctl.step(_nav(sim, st))
                st = sim.step(np.asarray(out.forces_n))
                if sim.verdict.status != "running" or (out.done and i > 10):
                    break
            if sim.verdict.status != "running":
                break
    return sim.verdict.status, sim.verdict.reason, log


@pytest.mark.parametrize(
    ("scenario", "mode"),
    [
        ("case_study", "dbm"),
        ("case_study", "sbm"),
        ("case_study_mirrored", "dbm"),
        ("pillars_current", "dbm"),
        ("obstacle_target", "dbm"),
        ("obstacle_target", "sbm"),
    ],
)
def test_pillar_missions_succeed_in_clear_water(scenario: str, mode: str) -> None:
    status, reason, log = run_episode(scenario, mode)
    assert status == "success", reason + "\n" + "\n".join(log)
    # 30 with the water's median; its upper quartile reads frames beside a pillar as murkier (slower).
    assert len(log) <= 34


def test_slightly_turbid_case_study_succeeds() -> None:
    status, reason, log = run_episode("case_study", "dbm", ntu=2.0)
    assert status == "success", reason + "\n" + "\n".join(log)


def test_murky_water_is_safe_even_when_it_cannot_see() -> None:
    status, reason, log = run_episode("case_study", "dbm", ntu=6.0, max_decisions=30)
    assert "collision" not in reason and "within" not in reason and "declared" not in reason, reason


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scenario", "mode"),
    [
        ("open_water_target", "dbm"),
        ("open_water_target", "sbm"),
        ("letter_choice", "dbm"),
        ("letter_choice", "sbm"),
        ("board_letter", "dbm"),
        ("tunnel", "dbm"),
        ("tunnel", "sbm"),
    ],
)
def test_other_task_families_succeed_in_clear_water(scenario: str, mode: str) -> None:
    """Buoy, lettered boards (find one / read one) and the tunnel, judged by the simulator."""
    status, reason, log = run_episode(scenario, mode, max_decisions=80)
    assert status == "success", reason + "\n" + "\n".join(log)
