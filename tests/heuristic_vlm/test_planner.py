"""The rule-based cloud brain: mission parsing, plans, refusals."""

from __future__ import annotations

import math

import cv2
import pytest

from services.camera.render import RenderParams, render_view
from services.heuristic_vlm.planner import make_plan, parse_mission
from shared.mission_spec import Avoid, MissionSpec, Step, TargetRef
from shared.scenario import load_scenario


@pytest.mark.parametrize(
    ("text", "steps", "avoid"),
    [
        (
            "Go to the farthest pillar while avoiding the middle one.",
            [Step(action="go_to", target=TargetRef(kind="pillar", rank="farthest"))],
            [Avoid(target=TargetRef(kind="pillar", rank="middle"))],
        ),
        (
            "Approach the nearest red buoy.",
            [Step(action="go_to", target=TargetRef(kind="buoy", rank="nearest", colour="red"))],
            [],
        ),
        (
            "Swim to the left-most column and stay clear of the posts",
            [Step(action="go_to", target=TargetRef(kind="pillar", rank="leftmost"))],
            [Avoid(target=TargetRef(kind="pillar"), every=True)],
        ),
        ("Which letter is on the board?", [Step(action="read", target=TargetRef(kind="board"))], []),
        (
            "Read the letter on the yellow sign",
            [Step(action="read", target=TargetRef(kind="board", colour="yellow"))],
            [],
        ),
        ("Pass through the gate.", [Step(action="pass_through", target=TargetRef(kind="gate"))], []),
        (
            "Go to the furthest pillar",
            [Step(action="go_to", target=TargetRef(kind="pillar", rank="farthest"))],
            [],
        ),
    ],
)
def test_parse_mission(text: str, steps: list[Step], avoid: list[Avoid]) -> None:
    assert parse_mission(text) == MissionSpec(steps=tuple(steps), avoid=tuple(avoid))


@pytest.mark.parametrize(
    "text",
    [
        "",
        "Sing a song.",
        "Go to the moon.",
        "Reach the shipwreck",
        "Go to the pillar while avoiding the sharks",
    ],
)
def test_unparseable_missions_get_a_refusal(text: str) -> None:
    assert isinstance(parse_mission(text), str)
    plan = make_plan(text, None)
    assert plan.steps == () and plan.refusal.startswith("Cannot plan")
    assert plan.reasoning.startswith("I cannot plan this: ")


def test_refusal_names_the_unknown_word() -> None:
    plan = make_plan("Go through the gate and then to the shipwreck.", None)
    assert plan.reasoning == "I cannot plan this: I do not know 'shipwreck'." and plan.steps == ()


def test_plan_reasoning_shows_the_typed_mission() -> None:
    plan = make_plan(
        "Keep 1.5 m from every pillar, go through the hoop, then read the sign on the left.", None
    )
    assert plan.reasoning.startswith(
        "Mission as I read it: 1 pass_through gate; 2 read board(leftmost) | avoid pillar[every, 1.5 m]."
    )
    # sub-tasks follow the steps in order: the gate first, then the board
    assert "Go through the gate" in plan.steps[0].instruction
    assert [s.instruction.split()[0] for s in plan.steps[1:]] == ["Turn", "Approach", "Read"]


def test_case_study_plan_from_the_rendered_snapshot() -> None:
    sc = load_scenario("case_study")
    img = render_view(sc, (0.0, 0.0, 1.5), (0.0, 0.0, 0.0), RenderParams(width=320, height=240))
    snap = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 60])[1].tobytes()
    plan = make_plan(sc.mission, snap)
    assert len(plan.steps) == 3
    assert "2 pillar(s)" in plan.reasoning and "hidden behind" in plan.reasoning
    # The near pillar is on the left, so the detour goes right of the middle one.
    assert "on its right side" in plan.steps[1].instruction
    assert "0.8 m" in plan.steps[2].instruction
    # Seen from a pose where the other pillar is on the right, it detours left.
    img2 = render_view(
        sc, (0.0, -1.4, 1.5), (0.0, 0.0, math.radians(12.0)), RenderParams(width=320, height=240)
    )
    plan2 = make_plan(sc.mission, cv2.imencode(".jpg", img2)[1].tobytes())
    assert plan2.steps and plan2.reasoning != plan.reasoning


def test_plans_for_other_missions() -> None:
    p = make_plan("Which letter is on the board?", None)
    assert [s.instruction.split()[0] for s in p.steps] == ["Turn", "Approach", "Read"]
    p = make_plan("Go to the nearest buoy and avoid the pillars", b"not a jpeg")
    assert len(p.steps) == 3 and "no usable snapshot" in p.reasoning
