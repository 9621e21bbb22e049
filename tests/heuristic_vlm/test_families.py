"""Buoys, lettered boards and openings in walls, on views rendered by the camera renderer, and the
policy's decisions on them (the other task families besides pillars)."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from services.camera.render import RenderParams, render_view
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm.planner import make_plan, parse_mission
from services.heuristic_vlm.policy import PolicyParams, PromptView, decide
from services.heuristic_vlm.vision import LETTERS, detect_blobs, detect_boards, detect_gap, read_letter
from services.mission.evaluation.generators import generate
from shared.scenario import load_scenario

P = PolicyParams()


def render(name: str, x: float, y: float, yaw_deg: float) -> np.ndarray:
    return render_view(load_scenario(name), (x, y, 1.5), (0.0, 0.0, math.radians(yaw_deg)), RenderParams())


def prompt(mission: str, last: str = "", sub_task: str = "") -> PromptView:
    dec, vel, why = "", "", ""
    if last:
        head, why = last.split(": ", 1)
        dec, vel = head.split()
    return PromptView(
        mission=mission,
        sub_task=sub_task,
        done_when="",
        last_decision=dec,
        last_velocity=vel,
        last_reasoning=why,
        mode="dbm" if sub_task else "sbm",
    )


@pytest.mark.parametrize(("dist_m", "yaw_off_deg"), [(4.6, 0.0), (3.0, 20.0), (1.5, -15.0), (0.8, 0.0)])
def test_buoy_range_and_bearing(dist_m: float, yaw_off_deg: float) -> None:
    bx, by = load_scenario("open_water_target").object("buoy").position_m
    ang = math.atan2(by, bx)
    # Camera (0.2 m ahead of the body) dist_m from the buoy's centre, looking yaw_off_deg right of it.
    x, y = bx - (dist_m + 0.2) * math.cos(ang), by - (dist_m + 0.2) * math.sin(ang)
    blobs = detect_blobs(render("open_water_target", x, y, math.degrees(ang) + yaw_off_deg))
    assert blobs, "no buoy found"
    b = blobs[0]
    assert abs(math.degrees(b.bearing_rad) + yaw_off_deg) < 3.0, b
    assert abs(b.range_m - dist_m) < 0.15 * dist_m, b


def test_boards_and_pillars_are_not_buoys() -> None:
    assert detect_blobs(render("letter_choice", 2.5, 1.2, 0.0)) == []
    assert detect_blobs(render("case_study", 0.0, 0.0, 0.0), colour="orange") == []


def test_templates_read_back_every_letter() -> None:
    wrong = []
    for ch in LETTERS:
        board = np.full((96, 96), 200, np.uint8)
        (lw, lh), _ = cv2.getTextSize(ch, cv2.FONT_HERSHEY_SIMPLEX, 2.688, 8)
        cv2.putText(
            board, ch, ((96 - lw) // 2, (96 + lh) // 2), cv2.FONT_HERSHEY_SIMPLEX, 2.688, 30, 8, cv2.LINE_AA
        )
        small = cv2.resize(board, (40, 40), interpolation=cv2.INTER_AREA)
        got, _ = read_letter(small)
        if got != ch:
            wrong.append((ch, got))
    assert not wrong


def test_blank_board_reads_no_letter() -> None:
    assert read_letter(np.full((40, 40), 200, np.uint8))[0] == ""


def test_letters_on_rendered_boards() -> None:
    boards = detect_boards(render("letter_choice", 2.0, 0.0, 0.0))
    assert [d.letter for d in boards] == ["A", "K", "R"]
    assert [round(math.copysign(1, d.bearing_rad)) if abs(d.bearing_rad) > 0.1 else 0 for d in boards] == [
        -1,
        0,
        1,
    ]
    far = detect_boards(render("letter_choice", 0.0, 0.0, 0.0))
    assert len(far) == 3  # seen, not yet readable: no guess
    assert all(d.letter in ("", "A", "K", "R") for d in far)
    near = detect_boards(render("board_letter", 2.5, 0.0, 0.0))
    assert [d.letter for d in near] == ["K"]
    assert abs(near[0].range_m - math.hypot(4.0 - 2.7, 0.3)) < 0.3


@pytest.mark.parametrize("dist_m", [0.9, 1.3])
@pytest.mark.parametrize("off_deg", [-20.0, 20.0])
def test_a_near_board_seen_at_an_angle_reads_its_letter(dist_m: float, off_deg: float) -> None:
    # The dim rim and the tank beside a board seen from 20 degrees off its axis once took the
    # threshold as ink, and the letter did not read from closer than about 2.5 m.
    sc = load_scenario("board_letter")
    b = sc.object("board")
    a = b.facing_rad + math.radians(off_deg)
    x, y = b.position_m[0] + (dist_m + 0.2) * math.cos(a), b.position_m[1] + (dist_m + 0.2) * math.sin(a)
    yaw = math.degrees(math.atan2(b.position_m[1] - y, b.position_m[0] - x))
    frame = render_view(sc, (x, y, 1.5), (0.0, 0.0, math.radians(yaw)), RenderParams())
    assert [d.letter for d in detect_boards(frame)] == ["K"]


def test_two_boards_overlapping_in_view_read_as_the_nearer_one() -> None:
    # Generated letter layout 1001: R (1.5 m ahead) in front of G (3.5 m), one bright box in view. It
    # read no letter and 1.0 m, so the vehicle thought it close enough and turned to and fro for 90 steps.
    sc = generate("letter", 1001).scenario
    boards = detect_boards(render_view(sc, (1.28, 1.03, 1.5), (0.0, 0.0, math.radians(56.0)), RenderParams()))
    assert [d.letter for d in boards] == ["R"]
    assert 1.2 < boards[0].range_m < 1.8  # camera to board: 1.46 m


@pytest.mark.parametrize("yaw_deg", [37.0, -90.0])
def test_the_lamp_glow_in_murky_water_shows_no_letter(yaw_deg: float) -> None:
    # In 10 NTU water the lamp's glow is a bright patch ahead in every frame; its noise read as a
    # letter ('D'), and an identify mission answered it at once.
    sc = generate("question", 1008).scenario
    p = dataclasses.replace(RenderParams(), turbidity_ntu=10.0)
    raw = render_view(sc, (0.0, 0.0, 1.5), (0.0, 0.0, math.radians(yaw_deg)), p)
    frame = enhance(raw, DEFAULT_STAGES, PipelineParams())
    assert [d.letter for d in detect_boards(frame)] == [""]


def test_gap_in_the_barrier() -> None:
    g = detect_gap(render("tunnel", 0.0, 0.0, 0.0))
    assert g is not None and abs(math.degrees(g.bearing_rad)) < 3.0
    assert abs(g.range_m - 4.3) < 0.6  # the far end of the passage, seen through it
    turned = detect_gap(render("tunnel", 0.0, 0.0, 20.0))
    assert turned is not None and -28.0 < math.degrees(turned.bearing_rad) < -12.0
    assert detect_gap(render("tunnel", 5.0, 0.0, 0.0)) is None  # past it: open water and a pillar
    assert detect_gap(render("open_water_target", 0.0, 0.0, 0.0)) is None  # no wall at all


def test_missions_parse() -> None:
    s = parse_mission("Find the board with the letter R and stop in front of it.")
    assert not isinstance(s, str) and [(x.action, x.target.kind, x.target.letter) for x in s.steps] == [
        ("go_to", "board", "R")
    ]
    s = parse_mission("Approach the board in front of you and report the letter written on it.")
    assert not isinstance(s, str) and [(x.action, x.target.kind, x.target.letter) for x in s.steps] == [
        ("read", "board", "")
    ]
    s = parse_mission("Go through the tunnel and then go to the red pillar.")
    assert not isinstance(s, str) and [(x.action, x.target.kind, x.target.colour) for x in s.steps] == [
        ("pass_through", "gate", ""),
        ("go_to", "pillar", "red"),
    ]
    plan = make_plan("Go through the tunnel and then go to the red pillar.", None)
    assert "through" in plan.steps[0].instruction and "red pillar" in plan.steps[-1].instruction


def test_buoy_is_approached_then_declared() -> None:
    mission = "Go to the orange buoy."
    first = decide(prompt(mission), render("open_water_target", 0.0, 0.0, 15.0), P)
    assert first.decision == "forward" and not first.mission_done
    # Close to it: slowly, never fast into it.
    bx, by = 4.5, 1.2
    near = decide(prompt(mission), render("open_water_target", bx - 1.0, by, 0.0), P)
    assert (near.decision, near.velocity) == ("forward", "low") and not near.mission_done, near.reasoning
    last = "forward low: I see an orange buoy. Map: Z(0.00,0.00,start) A(0.62,0.00,,0,orange)"
    close = decide(prompt(mission, last=last), render("open_water_target", bx - 0.62, by, 0.0), P)
    assert close.decision in ("hold", "forward") and close.velocity == "low", close.reasoning


def test_named_board_goal_and_identify_answer() -> None:
    mission = "Find the board with the letter R and stop in front of it."
    r = decide(prompt(mission), render("letter_choice", 2.0, 0.6, 10.0), P)
    assert (
        "R(" in r.reasoning and r.decision in ("right", "forward") and not r.mission_done
    )  # it knows where R is
    k_only = decide(prompt(mission), render("letter_choice", 2.0, 0.0, -15.0), P)
    assert not k_only.mission_done
    at = decide(prompt(mission), render("letter_choice", 3.7, 1.6, 0.0), P)
    assert at.mission_done and at.answer == "R"
    # Closer than that the board no longer fits the view: the map still says it is in front.
    last = "forward low: I see a board. Map: Z(0.00,0.00,start) R(0.72,0.00,board,0,white)"
    closer = decide(prompt(mission, last=last), render("letter_choice", 3.8, 1.6, 0.0), P)
    assert closer.decision in ("hold", "backward") and closer.velocity == "low"
    ask = "Approach the board in front of you and report the letter written on it."
    far = decide(prompt(ask), render("board_letter", 0.0, 0.0, 0.0), P)
    assert far.decision == "forward" and not far.mission_done
    near = decide(prompt(ask), render("board_letter", 2.8, 0.2, 0.0), P)
    assert near.mission_done and near.answer == "K", near.reasoning


def test_a_board_seen_once_far_off_is_gone_back_to() -> None:
    # Generated question layout 1000: the boards stand 6.5 and 8.3 m away. One shows at the edge of
    # the view and is lost head-on (the lamp's veil); the vehicle turned in place until the time limit.
    sc = generate("question", 1000).scenario
    mission = "Which sign has the letter K on it? Go there."

    def view(yaw_deg: float) -> np.ndarray:
        return render_view(sc, (0.0, 0.0, 1.5), (0.0, 0.0, math.radians(yaw_deg)), RenderParams())

    seen = decide(prompt(mission), view(75.0), P)  # a board 32 deg left, 5 m away
    assert ",unread," in seen.reasoning, seen.reasoning
    # Turned the other way instead (37 deg right): out of view, and the map still says where it is.
    back = decide(prompt(mission, last=f"right medium: {seen.reasoning}"), view(112.0), P)
    assert "I see no board" in back.reasoning
    assert back.decision == "left" and "go back to the board" in back.reasoning, back.reasoning


def test_an_unread_board_not_found_again_where_it_should_be_is_forgotten() -> None:
    mission = "Which sign has the letter K on it? Go there."
    empty = render("open_water_target", 0.0, 0.0, 180.0)  # nothing in view
    # 2 m ahead and not seen: one miss is kept (it is gone back to), the second forgets it.
    one = decide(
        prompt(mission, last="forward low: x. Map: Z(0.00,0.00,start) A(2.00,0.10,unread,0,white)"), empty, P
    )
    assert "unread,1," in one.reasoning and "go back to the board" in one.reasoning, one.reasoning
    two = decide(prompt(mission, last=f"{one.decision} {one.velocity}: {one.reasoning}"), empty, P)
    assert "unread" not in two.reasoning and "go back" not in two.reasoning, two.reasoning


def test_gate_comes_before_the_pillar_and_is_counted_down() -> None:
    mission = "Go through the tunnel and then go to the red pillar."
    r = decide(prompt(mission, sub_task="Go through the gate."), render("tunnel", 0.0, 0.0, 0.0), P)
    assert r.decision == "forward" and "Gate:" in r.reasoning and "m to go" in r.reasoning
    # Remembered distance left, less the last forward step; at zero the gate is passed.
    last = "forward low: I see an opening. Gate: 0.10 m to go. Map: Z(0.00,0.00,start)"
    done = decide(
        prompt(mission, last=last, sub_task="Go through the gate."), render("tunnel", 4.9, 0.0, 0.0), P
    )
    assert done.sub_task_done and "Gate: passed" in done.reasoning
    assert done.decision in ("right", "forward")  # the red pillar is ahead and to the right


@pytest.mark.parametrize("named", ["green", "red", "yellow"])
def test_an_orange_buoy_is_not_the_buoy_of_another_colour(named: str) -> None:
    # Close in front of the orange buoy, the other colour's score rises on it too; its colour
    # against the water beside it says orange, so it is an obstacle, never the goal.
    img = render("open_water_target", 3.5, 1.2, 0.0)
    r = decide(prompt(f"Go to the {named} buoy."), img, P)
    assert "is orange against its water" in r.reasoning, r.reasoning
    assert not r.mission_done and r.decision != "forward"
    # The orange buoy itself is not re-read as anything else.
    mine = decide(prompt("Go to the orange buoy."), img, P)
    assert "against its water" not in mine.reasoning and mine.decision == "forward", mine.reasoning
