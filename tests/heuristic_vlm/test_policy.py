"""The rule-based executor: single decisions on rendered views, memory, and the closed loop.

The closed loop here is kinematic (each decision moves the pose by its nominal 1-second motion:
forward 0.13/0.33/0.52 m, turns 19/37/56 deg) with the real renderer in the loop and every
decision going through the VLM client, the prompts and the HTTP API of the embedded server.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from services.camera.render import Renderer, RenderParams
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm import water
from services.heuristic_vlm.app import App
from services.heuristic_vlm.grammar import parse_mission
from services.heuristic_vlm.policy import (
    Landmark,
    PolicyParams,
    PromptView,
    _choose_goal,
    _in_sight,
    decide,
    inside_area,
    propagate,
    read_map,
    read_prompt,
    speed_cap,
    write_map,
)
from services.heuristic_vlm.vision import Detection
from shared.messages import SubTask
from shared.scenario import load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig

SC = load_scenario("case_study")
MISSION = SC.mission
P = PolicyParams()
FWD = dict(zip(("low", "medium", "high"), P.forward_m, strict=True))
TURN = dict(zip(("low", "medium", "high"), P.turn_deg, strict=True))


def render(x: float, y: float, yaw_deg: float, ntu: float = -1.0) -> np.ndarray:
    return Renderer(SC, RenderParams(width=320, height=240, turbidity_ntu=ntu)).render(
        (x, y, 1.5), (0.0, 0.0, math.radians(yaw_deg)), 0
    )


def view(last: str = "", mission: str = MISSION) -> PromptView:
    dec, vel, why = "", "", ""
    if last:
        head, why = last.split(": ", 1)
        dec, vel = head.split()
    return PromptView(
        mission=mission,
        sub_task="",
        done_when="",
        last_decision=dec,
        last_velocity=vel,
        last_reasoning=why,
        mode="sbm",
    )


def test_start_view_detours_instead_of_driving_at_the_middle_pillar() -> None:
    r = decide(view(), render(0.0, 0.0, 0.0), P)
    # The middle pillar is dead ahead; the way round it is to its right (the near one is left).
    assert r.decision in ("forward", "right") and "on its right side" in r.reasoning
    assert "straight ahead" in r.reasoning and "24 deg left" in r.reasoning
    assert "hidden behind" in r.reasoning and "Map:" in r.reasoning
    assert not r.mission_done
    # Two steps on, turned right, the middle pillar is on the left: not towards it.
    r2 = decide(view(f"{r.decision} {r.velocity}: {r.reasoning}"), render(0.52, 0.0, 0.0), P)
    assert r2.decision != "left"


def test_searches_when_nothing_is_visible() -> None:
    r = decide(view(), render(0.0, 0.0, 180.0), P)
    assert r.decision in ("left", "right") and "rotating to search: turning on the spot" in r.reasoning
    assert "Search: turned 0 deg" in r.reasoning and not r.mission_done


def test_search_in_clear_water_is_one_full_turn_then_not_found() -> None:
    img = render(0.0, 0.0, 180.0)
    last, decisions, turned = "", [], 0.0
    for _ in range(30):
        r = decide(view(last, mission="Go to the red buoy."), img, P)
        decisions.append(r.decision)
        if r.mission_done:
            break
        turned += TURN[r.velocity] if r.decision in ("left", "right") else 0.0
        last = f"{r.decision} {r.velocity}: {r.reasoning}"
    assert r.mission_done and r.answer == "not found" and "saw no red buoy" in r.reasoning, r.reasoning
    assert 360 <= turned < 360 + max(TURN.values()) and "forward" not in decisions


def test_search_in_murky_water_turns_goes_on_and_then_says_not_found() -> None:
    """Murky water (remembered; no image decodes): full turns with a leg straight on between them,
    and only after the last turn "not found"."""
    last, decisions, turned = "right medium: Water: 18,18,18,18,18 NTU over the last frames.", [], 0.0
    for _ in range(80):
        r = decide(view(last, mission="Go to the red buoy."), None, P)
        decisions.append((r.decision, r.velocity))
        if r.mission_done:
            break
        turned += TURN[r.velocity] if r.decision in ("left", "right") else 0.0
        last = f"{r.decision} {r.velocity}: {r.reasoning}"
    assert r.mission_done and r.answer == "not found", r.reasoning
    assert turned >= 4 * 360 - 1  # a turn before and after each of the three legs
    forwards = [v for d, v in decisions if d == "forward"]
    assert forwards and set(forwards) == {"low"}  # 0.6 m of visibility: never faster than low
    first_forward = [d for d, _ in decisions].index("forward")
    assert all(d in ("left", "right") for d, _ in decisions[:first_forward])  # a whole turn before a leg


def test_a_search_leg_never_drives_into_a_known_pillar() -> None:
    # Mid-leg, with a remembered pillar 0.6 m ahead: the leg ends and it turns instead.
    last = (
        "forward medium: Search: turned 0 deg, leg 1 of 3, 1.00 m to go. "
        "Map: Z(-1.00,0.00,start) A(0.60,0.00,,0,blue)"
    )
    r = decide(view(last, mission="Go to the red buoy."), render(0.0, 0.0, 180.0), P)
    assert r.decision in ("left", "right"), r.reasoning


def test_speed_follows_what_the_camera_can_see() -> None:
    # One cycle's travel plus its margin within 0.8 of the visibility (pillar rows of `uvla visibility`).
    assert [speed_cap(v, P) for v in (10.6, 1.57, 0.86, 0.62, 0.3)] == [2, 2, 1, 0, 0]
    r = decide(view(), render(0.0, 0.0, 0.0), P)
    assert "clear water" in r.reasoning and "at most high speed" in r.reasoning
    murky = decide(view(), None, P)
    assert "at most low speed" in murky.reasoning


def test_one_frame_is_not_enough_to_declare_the_goal() -> None:
    # In front of a pillar with no memory: seen once, so it holds and looks again before declaring.
    mission = "Go to the nearest pillar."
    first = decide(view(mission=mission), render(4.6, 0.3, 0.0), P)
    assert not first.mission_done and "look once more" in first.reasoning, first.reasoning
    again = decide(
        view(f"{first.decision} {first.velocity}: {first.reasoning}", mission), render(4.6, 0.3, 0.0), P
    )
    assert again.mission_done and again.decision == "hold", again.reasoning


def test_never_drives_into_a_pillar_filling_the_centre() -> None:
    # 0.5 m from the far pillar's surface, facing it: no forward.
    r = decide(view(), render(4.55, 0.3, 0.0), P)
    assert r.decision != "forward"
    img = np.zeros((240, 320, 3), np.uint8)
    img[:] = (60, 190, 220)  # a yellow surface right in front of the lens
    assert decide(view(), img, P).decision == "backward"


def test_reached_goal_holds_and_declares_done() -> None:
    # Approaching the far pillar with the middle one behind: the memory knows which is which.
    last = "forward low: I see a pillar. Map: A(1.03,0.0,far) B(-0.97,-0.3,middle) C(-2.67,-1.0,) Z(-4.47,-0.3,start)"
    r = decide(view(last), render(4.6, 0.3, 0.0), P)
    assert (r.decision, r.mission_done, r.sub_task_done) == ("hold", True, True)


def test_no_image_means_no_progress_claims() -> None:
    r = decide(view(), None, P)
    assert r.decision in ("left", "right", "hold") and not r.mission_done


def test_unknown_mission_holds() -> None:
    r = decide(view(mission="Sing a song."), render(0.0, 0.0, 0.0), P)
    assert r.decision == "hold" and "cannot act" in r.reasoning


def test_map_round_trip_and_motion_propagation() -> None:
    marks = [Landmark("A", 2.0, 0.0, "middle"), Landmark("B", 1.0, -1.0, "", 1)]
    assert read_map("blah. " + write_map(marks)) == marks
    propagate(marks, "forward", "high", P)
    assert marks[0].x == pytest.approx(2.0 - 0.52)
    propagate(marks, "right", "low", P)  # turning right puts what was ahead on the left
    assert marks[0].y < 0 and marks[0].bearing() == pytest.approx(-math.radians(19.0))


def _closed_loop(
    mode: str, ntu: float = -1.0, enhanced: bool = False, steps: int = 45
) -> tuple[str, list[str]]:
    rend = Renderer(SC, RenderParams(width=320, height=240, turbidity_ntu=ntu))
    far, mid = SC.object("far_pillar"), SC.object("middle_pillar")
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
            reply, _ = Planner(client).plan(MISSION, frame(), "")
            plan = list(reply.sub_tasks)
        ex = Executor(client, mode)  # type: ignore[arg-type]
        idx = 0
        for _ in range(steps):
            sub = plan[idx] if plan else None
            d, _ = ex.decide(MISSION, sub, idx, plan, log[-5:], "depth 1.50 m", frame())
            log.append(f"{d.decision} {d.velocity}: {d.reasoning}")
            if d.decision == "forward":
                x += FWD[d.velocity] * math.cos(yaw)
                y += FWD[d.velocity] * math.sin(yaw)
            elif d.decision == "backward":
                x -= FWD[d.velocity] * math.cos(yaw)
                y -= FWD[d.velocity] * math.sin(yaw)
            elif d.decision in ("left", "right"):
                yaw += math.radians(TURN[d.velocity]) * (1 if d.decision == "right" else -1)
            if any(o.distance_m(x, y) < 0.3 for o in SC.objects):
                return "collision", log
            if mid.distance_m(x, y) < SC.success.clearance_m:
                return "too close to the middle pillar", log
            if far.distance_m(x, y) <= SC.success.goal_radius_m:
                return "success", log
            if d.mission_done:
                return "declared done too early", log
            if plan and d.sub_task_done and idx < len(plan) - 1:
                idx += 1
    return "timeout", log


@pytest.mark.parametrize(("mode", "enhanced"), [("dbm", False), ("sbm", False), ("dbm", True)])
def test_case_study_closed_loop_succeeds(mode: str, enhanced: bool) -> None:
    outcome, log = _closed_loop(mode, enhanced=enhanced)
    assert outcome == "success", "\n".join(log)
    assert len(log) < 30
    assert all("I see" in line for line in log)  # every step states what it saw


def test_murky_water_never_collides() -> None:
    outcome, log = _closed_loop("dbm", ntu=6.0, steps=25)
    assert outcome in ("success", "timeout"), "\n".join(log)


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
                assert not n.startswith(("shared.scenario", "services.sim", "services.camera")), (
                    path.name,
                    n,
                )


def test_same_image_and_text_same_answer_whatever_the_world() -> None:
    """The answer is a function of the request alone: the same frame shown in another world gives it."""
    img = render(0.0, 0.0, 0.0)
    a = decide(view(), img, P)
    b = decide(view(), img.copy(), P)
    assert a == b
    # Shown a frame with the pillars moved (another world), it answers differently: it looks.
    other = render(0.0, 0.0, 25.0)
    assert decide(view(), other, P).reasoning != a.reasoning


GUARDED = "(collision guard: forward medium refused: fence 0.40 m from the hull would come within 0.07 m) "


def test_after_the_guard_refused_a_move_it_turns_instead_of_asking_again() -> None:
    """The vehicle's guard held the last forward (its memory starts with the reason): the same move
    would only be refused again, so the policy turns and says why; the map stays last in the text."""
    wanted = decide(view(), render(0.0, 0.0, 0.0), P)
    assert wanted.decision == "forward", wanted.reasoning
    r = decide(view(f"hold low: {GUARDED}{wanted.reasoning}"), render(0.0, 0.0, 0.0), P)
    assert r.decision in ("left", "right") and r.velocity == "medium", r.reasoning
    assert "The collision guard refused my last move" in r.reasoning
    assert r.reasoning.index("collision guard refused") < r.reasoning.index("Map:")
    # A hold the model chose itself is no refusal: the same view goes forward again.
    assert decide(view(f"hold low: {wanted.reasoning}"), render(0.0, 0.0, 0.0), P).decision == "forward"


def test_a_refused_search_leg_ends_and_the_search_turns_away_from_the_edge() -> None:
    last = f"hold low: {GUARDED}Search: turned 0 deg, leg 1 of 3, 1.00 m to go. Map: Z(-1.00,0.00,start)"
    r = decide(view(last, mission="Go to the red buoy."), None, P)
    assert r.decision in ("left", "right"), r.reasoning
    assert "Search: turned 180 deg, leg 1 of 3, 0.00 m to go." in r.reasoning, r.reasoning


def _det(range_m: float, bearing_deg: float = 0.0, clipped: bool = False) -> Detection:
    half = math.asin(min(1.0, 0.25 / range_m))
    return Detection(
        kind="pillar",
        x0_px=150.0,
        x1_px=170.0,
        width_px=320,
        bearing_rad=math.radians(bearing_deg),
        half_angle_rad=half,
        range_m=range_m,
        surface_m=range_m - 0.25,
        contrast=50.0,
        clipped=clipped,
        occluded=False,
    )


def test_the_operating_area_and_the_pose_come_from_the_vehicle_state_line() -> None:
    user = (
        'Mission: "Go to the red pillar."\n'
        "Vehicle state: position north 1.00 m, east -2.00 m; depth 1.50 m; heading 90.0 deg; "
        "speed 0.00 m/s; operating area north -2 to 7 m, east -5.5 to 5.5 m\n"
    )
    v = read_prompt("", user)
    assert v.pose is not None and v.pose[:2] == (1.0, -2.0) and v.pose[2] == pytest.approx(math.pi / 2)
    assert v.area == (-2.0, 7.0, -5.5, 5.5)
    # Heading east from (1, -2): 6 m ahead is east 4.2 (inside), 8 m ahead is east 6.2 (beyond the wall).
    assert inside_area(v, _det(6.0), P.camera) and not inside_area(v, _det(8.0), P.camera)
    assert inside_area(v, _det(8.0, clipped=True), P.camera)  # a cut band's range is only a bound
    assert read_prompt("", 'Mission: "x"\nVehicle state: vehicle state unknown\n').area is None


def test_detections_beyond_the_area_or_the_waters_reach_are_left_out_and_said() -> None:
    v = dataclasses.replace(view(), pose=(0.0, 0.0, 0.0), area=(-5.0, 3.0, -8.0, 8.0))
    img = render(0.0, 0.0, 0.0)
    near = decide(dataclasses.replace(v, area=(-5.0, 15.0, -8.0, 8.0)), img, P)
    assert "operating area" not in near.reasoning
    r = decide(v, img, P)  # the case study's pillars stand 4.5-8 m ahead: beyond north 3 m
    assert "beyond the operating area's edge" in r.reasoning and "Map: Z(0.00,0.00,start)" in r.reasoning
    kept, said = _in_sight([_det(1.0), _det(4.0), _det(4.0, clipped=True)], water_ntu=10.0)
    assert [d.range_m for d in kept] == [1.0, 4.0] and kept[1].clipped and "farther than this water" in said
    assert len(_in_sight([_det(4.0)], water_ntu=0.5)[0]) == 1


def test_a_place_already_looked_behind_is_not_guessed_again() -> None:
    """A coloured target not in view may be hidden behind another object; once the vehicle has been
    there (or the place is beyond the operating area) that object is marked checked and not used
    again, so the guesses end and the search (then "not found") takes over."""
    spec = parse_mission("Go to the red pillar.")
    assert not isinstance(spec, str)
    marks = [Landmark("Z", -2.0, 0.0, "start"), Landmark("A", 2.0, 0.0, colour="orange", hits=3)]
    goal, note = _choose_goal(spec, marks, P)
    assert goal is not None and goal.role == "hidden" and "hidden behind" in note
    assert marks[1].role == "hider"
    goal.x, goal.y = 0.3, 0.0  # arrived where it could hide
    goal, note = _choose_goal(spec, marks, P)
    assert goal is None and "not behind it either" in note and marks[1].role == "checked"
    assert not any(m.role == "hidden" for m in marks)
    goal, note = _choose_goal(spec, marks, P)
    assert goal is None and not any(m.role == "hidden" for m in marks)  # no new guess: search
    # A guessed place beyond the area's edge is dropped at once.
    v = dataclasses.replace(view(), pose=(0.0, 0.0, 0.0), area=(-5.0, 4.5, -8.0, 8.0))
    marks = [Landmark("Z", -2.0, 0.0, "start"), Landmark("A", 3.0, 0.0, colour="orange", hits=3)]
    first, _ = _choose_goal(spec, marks, P, v)  # the guess: 2 m beyond A, north 5.9
    assert first is not None and first.role == "hidden"
    again, note = _choose_goal(spec, marks, P, v)
    assert again is None and "beyond the operating area" in note and marks[1].role == "checked"


def test_the_water_is_its_upper_quartile_over_the_last_frames() -> None:
    assert water.smoothed([0.5, 0.5, 0.5, 0.5, 18.0]) == 0.5  # one odd frame is outvoted
    assert water.smoothed([10.0, 10.0, 5.0, 2.0, 0.5]) == 10.0  # frames near objects read clearer
    assert water.smoothed([5.0]) == 5.0 and water.smoothed([0.5, 10.0]) == 10.0
