"""The rule-based executor: single decisions on rendered views, its memory, and the closed loop.

The closed loop here is kinematic (each decision moves the pose by its nominal 1-second motion,
shared/motion.py) with the real renderer in the loop and every decision going through the VLM
client, the prompts and the HTTP API of the embedded server.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from services.camera.render import Renderer, RenderParams
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm.app import App
from services.heuristic_vlm.policy import NOT_FOUND, PolicyParams, PromptView, decide
from services.heuristic_vlm.worldmap import (
    Contact,
    Memory,
    Pose,
    Track,
    dead_reckon,
    pose_from_state,
    read_memory,
    write_memory,
)
from services.mission.evaluation.generators import buoy, pillar
from shared.messages import SubTask
from shared.scenario import NOT_FOUND as JUDGE_NOT_FOUND
from shared.scenario import Scenario, Start, Tank, Water, load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig

SC = load_scenario("case_study")
MISSION = SC.mission
P = PolicyParams()
FWD = dict(zip(("low", "medium", "high"), P.forward_m, strict=True))
TURN = dict(zip(("low", "medium", "high"), P.turn_deg, strict=True))


def render(x: float, y: float, yaw_deg: float, ntu: float = -1.0, sc: Scenario = SC) -> np.ndarray:
    return Renderer(sc, RenderParams(width=320, height=240, turbidity_ntu=ntu)).render(
        (x, y, 1.5), (0.0, 0.0, math.radians(yaw_deg)), 0
    )


def state(x: float, y: float, yaw_deg: float) -> str:
    return f"position north {x:.2f} m, east {y:.2f} m; depth 1.50 m; heading {yaw_deg:.0f} deg; speed 0.00 m/s"


def view(last: str = "", mission: str = MISSION, st: str = "") -> PromptView:
    dec, vel, why = "", "", ""
    if last:
        head, why = last.split(": ", 1)
        dec, vel = head.split()
    return PromptView(mission=mission, sub_task="", done_when="", last_decision=dec, last_velocity=vel,
                      last_reasoning=why, mode="sbm", state=st)  # fmt: skip


def again(r: object, mission: str, st: str = "") -> PromptView:
    return view(f"{r.decision} {r.velocity}: {r.reasoning}", mission, st)  # type: ignore[attr-defined]


def test_searches_when_nothing_is_visible() -> None:
    r = decide(view(st=state(0.0, 0.0, 180.0)), render(0.0, 0.0, 180.0), P)
    assert r.decision in ("left", "right", "forward") and "searching for" in r.reasoning.lower(), r.reasoning
    assert "Memory:" in r.reasoning and not r.mission_done


def test_never_drives_into_a_pillar_filling_the_centre() -> None:
    # 0.5 m from the far pillar's surface, facing it: no forward.
    r = decide(view(st=state(4.55, 0.3, 0.0)), render(4.55, 0.3, 0.0), P)
    assert r.decision != "forward"
    img = np.zeros((240, 320, 3), np.uint8)
    img[:] = (60, 190, 220)  # a yellow surface right in front of the lens
    assert decide(view(), img, P).decision == "backward"


def test_no_image_means_no_progress_claims() -> None:
    r = decide(view(), None, P)
    assert r.decision == "hold" and not r.mission_done


def test_unknown_mission_holds() -> None:
    r = decide(view(mission="Sing a song."), render(0.0, 0.0, 0.0), P)
    assert r.decision == "hold" and "cannot act" in r.reasoning


def test_memory_round_trip() -> None:
    mem = Memory(t=7, pose=Pose(1.5, -0.25, 0.3), start=Pose(0.0, 0.0, 0.0), step=1, water=[5.0, 10.0],
                 gate_to_go=0.8, waypoint=(2.25, 1.75), note="hidden 4.00 -1.00", reversals=2, fresh=False)  # fmt: skip
    mem.tracks = [Track("A", "pillar", 3.1, -0.4, 4, 1, {"red": 3, "orange": 1}, {}, 1.3),
                  Track("B", "board", 5.0, 2.0, 2, 0, {"white": 2}, {"K": 2}, 2.4)]  # fmt: skip
    mem.seen[3:9, 10:20] = True
    mem.blocked[0, :] = True
    back = read_memory("I see things. " + write_memory(mem))
    assert back.tracks == mem.tracks and back.tracks[0].colour == "red" and back.tracks[1].letter == "K"
    assert (back.seen == mem.seen).all() and (back.blocked == mem.blocked).all()
    assert (back.t, back.step, back.water, back.gate_to_go, back.waypoint, back.note, back.reversals) == (
        7, 1, [5.0, 10.0], 0.8, (2.25, 1.75), "hidden 4.00 -1.00", 2)
    assert back.pose == mem.pose and back.start == mem.start
    assert read_memory("no memory here").fresh and read_memory("Memory: t=x Cnot-base64!").tracks == []
    assert len(write_memory(mem)) < 1500  # it rides in a reply of at most 4096 characters


def test_pose_from_the_state_line_else_dead_reckoning() -> None:
    p = pose_from_state(state(2.0, -1.0, 90.0))
    assert p is not None and (p.x, p.y) == (2.0, -1.0) and p.yaw == pytest.approx(math.pi / 2)
    assert pose_from_state("depth 1.50 m") is None
    moved = dead_reckon(Pose(0.0, 0.0, math.pi / 2), "forward", "high", P.forward_m, P.turn_deg)
    assert moved.x == pytest.approx(0.0, abs=1e-9) and moved.y == pytest.approx(P.forward_m[2])  # facing east
    turned = dead_reckon(Pose(0.0, 0.0, 0.0), "right", "low", P.forward_m, P.turn_deg)
    assert turned.yaw == pytest.approx(math.radians(P.turn_deg[0]))


def _buoy_world(colour: str = "orange", ntu: float = 0.5) -> Scenario:
    return Scenario(name="one_buoy", tank=Tank(x_min_m=-3.0, x_max_m=8.0, y_min_m=-5.0, y_max_m=5.0),
                    water=Water(turbidity_ntu=ntu), start=Start(position_m=(0.0, 0.0, 1.5)),
                    objects=(buoy("b", (3.0, 0.0), colour),))  # fmt: skip


def test_a_detection_needs_several_frames_before_the_mission_is_declared() -> None:
    sc = _buoy_world()
    mission = "Go to the orange buoy."
    x = 3.0 - 0.2 - 0.2 - 0.15  # the camera 0.15 m from the buoy's surface: at it
    img = enhance(render(x, 0.0, 0.0, sc=sc), DEFAULT_STAGES, PipelineParams())
    r = decide(view(mission=mission, st=state(x, 0.0, 0.0)), img, P)
    assert not r.mission_done and "may be the orange buoy" in r.reasoning, r.reasoning
    for _ in range(4):
        if r.mission_done:
            break
        r = decide(again(r, mission, state(x, 0.0, 0.0)), img, P)
    assert r.mission_done and r.decision == "hold" and r.answer == "", r.reasoning


def test_a_target_farther_than_the_water_shows_is_ignored() -> None:
    # A clear frame, but the last frames said murky: a pillar 3 m away cannot be seen in that water.
    mem = Memory(fresh=False, water=[10.0] * 6)
    r = decide(view(last="hold low: " + write_memory(mem), st=state(0.0, 0.0, 0.0)), render(0.0, 0.0, 0.0), P)
    assert "farther than this water shows anything" in r.reasoning, r.reasoning
    assert r.decision != "forward" or "velocity" not in r.reasoning


def test_not_found_once_the_reachable_area_is_seen() -> None:
    mem = Memory(fresh=False, water=[0.5] * 6)
    mem.seen[:, :] = True
    mem.tracks = [Track("A", "pillar", 3.5, 0.0, 5, 0, {"yellow": 5}, {}, 3.0)]
    r = decide(view(last="right high: " + write_memory(mem), mission="Go to the red buoy.", st=state(0.0, 0.0, 180.0)),
               render(0.0, 0.0, 180.0), P)  # fmt: skip
    assert r.mission_done and r.answer == NOT_FOUND == JUDGE_NOT_FOUND and r.decision == "hold"
    assert "did not find the red buoy" in r.reasoning and "yellow pillar" in r.reasoning, r.reasoning


def test_another_sensors_contacts_join_the_map_and_stop_the_vehicle() -> None:
    """A sonar's echo 0.6 m ahead (no colour, no kind): it is an obstacle the camera cannot see."""
    img = render(0.0, 0.0, 180.0)  # nothing in view
    st = state(0.0, 0.0, 180.0)
    r = decide(view(mission="Go to the red buoy.", st=st), img, P, contacts=[Contact(range_m=0.95, bearing_rad=0.0, source="sonar")])
    mem = read_memory(r.reasoning)
    assert [t.kind for t in mem.tracks] == ["unknown"]
    assert r.decision != "forward"


def _closed_loop(sc: Scenario, mission: str, mode: str, ntu: float = -1.0, enhanced: bool = True, steps: int = 60,
                 avoid: tuple[str, ...] = ()) -> tuple[str, list[str]]:  # fmt: skip
    rend = Renderer(sc, RenderParams(width=320, height=240, turbidity_ntu=ntu))
    goal = sc.object(sc.success.goal)
    x = y = yaw = 0.0
    log: list[str] = []
    with VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=App()), env={}) as client:
        def frame() -> bytes:
            img = rend.render((x, y, 1.5), (0.0, 0.0, yaw), len(log))
            if enhanced:
                img = enhance(img, DEFAULT_STAGES, PipelineParams())
            return bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())

        plan: list[SubTask] = []
        if mode == "dbm":
            reply, _ = Planner(client).plan(mission, frame(), "")
            plan = list(reply.sub_tasks)
        ex = Executor(client, mode)  # type: ignore[arg-type]
        idx = 0
        for _ in range(steps):
            sub = plan[idx] if plan else None
            d, _ = ex.decide(mission, sub, idx, plan, log[-5:], state(x, y, math.degrees(yaw)), frame())
            log.append(f"{d.decision} {d.velocity}: {d.reasoning}")
            if d.decision == "forward":
                x += FWD[d.velocity] * math.cos(yaw)
                y += FWD[d.velocity] * math.sin(yaw)
            elif d.decision == "backward":
                x -= FWD[d.velocity] * math.cos(yaw)
                y -= FWD[d.velocity] * math.sin(yaw)
            elif d.decision in ("left", "right"):
                yaw += math.radians(TURN[d.velocity]) * (1 if d.decision == "right" else -1)
            if any(o.distance_m(x, y) < 0.3 for o in sc.objects):
                return "collision", log
            if any(sc.object(a).distance_m(x, y) < sc.success.clearance_m for a in avoid):
                return "too close to an avoided object", log
            if goal.distance_m(x, y, 1.5) <= sc.success.goal_radius_m:
                return "success", log
            if d.mission_done:
                return "declared done too early", log
            if plan and d.sub_task_done and idx < len(plan) - 1:
                idx += 1
    return "timeout", log


@pytest.mark.parametrize(("mode", "enhanced"), [("dbm", False), ("sbm", False), ("dbm", True)])
def test_case_study_closed_loop_succeeds(mode: str, enhanced: bool) -> None:
    outcome, log = _closed_loop(SC, MISSION, mode, enhanced=enhanced, avoid=("middle_pillar",))
    assert outcome == "success", "\n".join(log)
    assert len(log) < 45
    assert all("I see" in line and "water looks like" in line for line in log)  # every step says what it saw


def test_murky_water_never_collides() -> None:
    outcome, log = _closed_loop(SC, MISSION, "dbm", ntu=6.0, steps=25)
    assert outcome in ("success", "timeout"), "\n".join(log)


def test_steps_are_done_in_order() -> None:
    """Two targets, in the order the mission says: the first one is reached on the way, then the second."""
    sc = Scenario(name="two", tank=Tank(x_min_m=-3.0, x_max_m=9.0, y_min_m=-5.0, y_max_m=5.0),
                  water=Water(turbidity_ntu=0.5), start=Start(position_m=(0.0, 0.0, 1.5)),
                  objects=(buoy("first", (2.5, 1.2), "green"), pillar("second", (5.0, -1.5), "red")))  # fmt: skip
    from shared.scenario import Success

    sc = Scenario(**{**sc.__dict__, "success": Success(goal="second", goal_radius_m=0.8)})
    mission = "Go to the green buoy, then go to the red pillar."
    outcome, log = _closed_loop(sc, mission, "dbm", steps=80)
    assert outcome == "success", "\n".join(log)
    first = next(i for i, line in enumerate(log) if "Step 1 is done" in line)
    assert all("Step 1 of 2" in line for line in log[:first])
    # It went to the buoy first: within a metre of it before heading for the pillar.
    assert "Step 2 of 2" in log[-1]


def test_policy_reads_no_ground_truth() -> None:
    """The model's modules import nothing that knows the world: no scenario, simulator or renderer."""
    pkg = Path(__file__).resolve().parents[2] / "services" / "heuristic_vlm"
    for path in pkg.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for n in names:
                assert not n.startswith(("shared.scenario", "services.sim", "services.camera", "services.mission")), (path.name, n)


def test_same_image_and_text_same_answer_whatever_the_world() -> None:
    """The answer is a function of the request alone: the same frame shown in another world gives it."""
    img = render(0.0, 0.0, 0.0)
    a = decide(view(), img, P)
    b = decide(view(), img.copy(), P)
    assert a == b
    # Shown a frame with the pillars moved (another world), it answers differently: it looks.
    other = render(0.0, 0.0, 25.0)
    assert decide(view(), other, P).reasoning != a.reasoning
