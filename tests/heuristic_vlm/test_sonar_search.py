"""The sonar-led search of the embedded executor in murky water: the echo memory it carries from step
to step, the camera's candidates checked against the echoes, and closed-loop episodes on generated
layouts at 18 NTU, where the camera sees about 0.6 m and the sonar 10 m."""

from __future__ import annotations

import dataclasses
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.heuristic_vlm.policy import Landmark, PolicyParams, PromptView, _check_with_sonar, decide
from services.heuristic_vlm.sonar_view import (
    MAX_UNHEARD,
    Contact,
    EchoMemory,
    centre_body,
    read_echoes,
    to_body,
    to_world,
    update_echoes,
)
from services.mission.benchmark import EpisodeSpec, episode_inputs
from services.mission.inprocess import run_composed
from services.mission.runner import overrides

POSE = (1.0, 2.0, math.radians(30.0))  # north m, east m, heading
AREA = (-2.0, 12.0, -6.0, 8.0)


def echo(range_m: float, bearing_deg: float, width_m: float = 0.3, kind: str = "object") -> Contact:
    return Contact(
        range_m=range_m, bearing_rad=math.radians(bearing_deg), strength=200, width_m=width_m, kind=kind
    )  # type: ignore[arg-type]


def test_world_and_body_frames_are_each_others_inverse() -> None:
    for x, y in [(3.0, 0.0), (0.5, -2.0), (-1.0, 4.0)]:
        n, e = to_world(POSE, x, y)
        assert to_body(POSE, n, e) == pytest.approx((x, y))
    # Straight ahead at 30 deg heading: north-east.
    n, e = to_world(POSE, 2.0, 0.0)
    assert (n - POSE[0], e - POSE[1]) == pytest.approx((2.0 * math.cos(POSE[2]), 2.0 * math.sin(POSE[2])))


def test_the_echo_memory_survives_the_reply_text() -> None:
    mem = EchoMemory(
        goal=(4.25, -1.5), unheard=2, closest_m=3.1, stalled=1, checked=[(0.5, 0.5), (6.0, 2.25)]
    )
    back = read_echoes(f"I see no buoy. {mem.text()} No orange buoy in view. Map: Z(0.00,0.00,start)")
    assert (back.goal, back.unheard, back.closest_m, back.stalled) == ((4.25, -1.5), 2, 3.1, 1)
    assert back.checked == [(0.5, 0.5), (6.0, 2.25)]
    assert read_echoes("no memory here").goal is None and read_echoes("").checked == []


def test_compact_echoes_inside_the_area_and_not_yet_checked_are_the_candidates() -> None:
    contacts = [echo(4.0, 0.0), echo(3.0, -40.0), echo(5.0, 20.0, width_m=6.0, kind="wall"), echo(0.4, 10.0)]
    mem = update_echoes("", contacts, POSE, AREA)
    assert len(mem.candidates) == 2  # the wall and the echo within the old ring-down blank are not
    ahead = to_world(POSE, 0.15 + 4.25, 0.0)  # the head is 0.15 m ahead; the centre 0.25 m behind the echo
    assert any(math.dist(pt, ahead) < 1e-6 for pt, _ in mem.candidates)
    # Checked: it is no candidate any more.
    checked = update_echoes(EchoMemory(checked=[ahead]).text(), contacts, POSE, AREA)
    assert len(checked.candidates) == 1
    # Next to the operating area's edge: a piece of the tank's wall, not an object.
    edge = (POSE[0] - 10.0, POSE[0] + 4.8, -20.0, 20.0)
    assert not any(
        math.dist(pt, ahead) < 1e-6 for pt, _ in update_echoes("", contacts, POSE, edge).candidates
    )


def test_a_goal_follows_its_echo_and_is_given_up_only_when_it_should_be_heard() -> None:
    goal = to_world(POSE, 0.15 + 5.25, 0.0)
    heard = echo(5.3, 1.0)
    moved = update_echoes(EchoMemory(goal=goal).text(), [heard], POSE, AREA)
    now = to_world(POSE, *centre_body(heard))
    # Half-way to where it is heard now: one ping's echo is noisy, the memory smooths it.
    assert moved.goal == pytest.approx(((goal[0] + now[0]) / 2, (goal[1] + now[1]) / 2), abs=0.01)
    assert moved.unheard == 0
    text = EchoMemory(goal=goal).text()
    for _ in range(MAX_UNHEARD):
        mem = update_echoes(text, [], POSE, AREA)
        text = mem.text()
    assert (
        mem.goal is None and mem.checked == [pytest.approx(goal, abs=0.01)] and "no longer heard" in mem.said
    )
    # Behind a nearer echo on its bearing it is in the acoustic shadow: unheard, but not gone.
    shadowed = EchoMemory(goal=goal).text()
    for _ in range(MAX_UNHEARD + 2):
        shadowed = update_echoes(shadowed, [echo(2.0, 2.0, width_m=0.5)], POSE, AREA).text()
    assert read_echoes(shadowed).goal == pytest.approx(goal, abs=0.01)


def test_a_pillar_the_sonar_does_not_hear_is_left_out_and_one_it_hears_moves_onto_its_echo() -> None:
    mem = update_echoes("", [echo(2.0, 0.0)], POSE, AREA)
    seen = Landmark("A", 2.9, 0.1, colour="red")  # the camera's range errs long; the bearing is close
    ghost = Landmark("B", 1.5, -1.2, colour="red")  # lamp-lit water: nothing there for the sonar
    glow = Landmark("C", 0.8, 0.0, colour="white")  # the lamp's hot spot, always ahead
    behind = Landmark("D", -1.0, 0.5, colour="blue")  # outside the fan: nothing to tell, kept as it is
    start = Landmark("Z", 0.0, 0.0, "start")
    marks = [seen, ghost, glow, behind, start]
    said = _check_with_sonar(marks, mem)
    assert marks == [seen, behind, start] and "2 pillar(s)" in said
    assert (seen.x, seen.y) == pytest.approx((0.15 + 2.25, 0.0))
    assert (behind.x, behind.y) == (-1.0, 0.5)
    assert _check_with_sonar(marks, mem) == ""


def view(pose: tuple[float, float, float], last: str = "", decision: str = "") -> PromptView:
    return PromptView(
        mission="Go to the red pillar.",
        sub_task="",
        done_when="",
        last_decision=decision,
        last_velocity="medium" if decision else "",
        last_reasoning=last,
        mode="sbm",
        pose=pose,
        area=AREA,
    )


MURK = np.full((240, 320, 3), (60, 70, 55), np.uint8)  # nothing but murk in the camera


def test_with_only_murk_in_the_camera_the_search_closes_in_on_an_echo_and_checks_it_off() -> None:
    params = PolicyParams(water_ntu=18.0, visibility_m=0.6)
    first = decide(view(POSE), MURK, params, sonar=[echo(4.0, 0.0)])
    assert (first.decision, first.velocity) == ("forward", "high")
    assert "the sonar hears an object" in first.reasoning and "Echo goal (" in first.reasoning
    goal = read_echoes(first.reasoning).goal
    assert goal is not None and math.dist(goal, to_world(POSE, 4.4, 0.0)) < 0.01
    # Off to the side: it turns towards it.
    side = decide(view(POSE), MURK, params, sonar=[echo(4.0, -50.0)])
    assert side.decision == "left"
    # Beside the echo and the camera sees no red pillar there: checked, and the search goes on.
    beside = (goal[0] - 0.8 * math.cos(POSE[2]), goal[1] - 0.8 * math.sin(POSE[2]), POSE[2])
    there = decide(view(beside, first.reasoning, "forward"), MURK, params, sonar=[echo(0.4, 0.0)])
    mem = read_echoes(there.reasoning)
    assert mem.goal is None and any(math.dist(c, goal) < 0.2 for c in mem.checked)
    assert "see no red pillar there" in there.reasoning and not there.mission_done


def test_without_the_navigation_the_fan_steers_as_before() -> None:
    params = PolicyParams(water_ntu=18.0, visibility_m=0.6)
    r = decide(dataclasses.replace(view(POSE), pose=None), MURK, params, sonar=[echo(4.0, -35.0)])
    assert r.decision == "left" and "Echo goal" not in r.reasoning


def _episode(task: str, seed: int, sonar: bool) -> dict[str, Any]:
    spec = EpisodeSpec(task, 18.0, seed=seed, layout="generated")
    with tempfile.TemporaryDirectory(prefix="uvla-test-sonar-") as d:
        opts, _, _ = episode_inputs(spec, Path(d))
        opts = dataclasses.replace(opts, sonar=sonar)
        return run_composed(opts, overrides(opts), max_wall_s=300.0)


def test_at_18_ntu_the_sonar_leads_round_the_pillar_to_avoid_to_the_target() -> None:
    """A generated avoid layout the search was not tuned on (seed 2001): the red pillar to avoid
    stands 3.6 m out, across the line to the green target 6.2 m away, and the camera sees 0.6 m.
    With the sonar the vehicle closes in on each echo, tells them apart up close and reaches the
    target without touching anything (the stateless turn-to-the-nearest-echo of before ran out of
    time here); the camera alone does not reach it."""
    with_sonar = _episode("avoid", 2001, sonar=True)
    assert with_sonar["outcome"] == "success", with_sonar["reason"]
    assert with_sonar["collisions"] == 0
    camera_only = _episode("avoid", 2001, sonar=False)
    assert camera_only["outcome"] == "failure", camera_only["reason"]
