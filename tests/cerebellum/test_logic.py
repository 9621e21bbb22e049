"""Pure logic of the cerebellum: plan progress, contextual closure, fallbacks, budgets, frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.cerebellum import logic
from services.cerebellum.logic import FrameError, MissionRun, Rules, StepContext
from shared.messages import (
    MAX_TEXT,
    CameraFrame,
    EnhancedFrame,
    Mission,
    ModelDecision,
    NavState,
    Plan,
    SubTask,
)
from shared.wire import decode, encode

MISSION = Mission(mission_id=1, text="go to the farthest pillar and avoid the middle one")


def plan(*instr: str, mission: str = MISSION.text, ok: bool = True) -> Plan:
    return Plan(
        request_id=1,
        mission=mission,
        sub_tasks=tuple(SubTask(instruction=i, done_when="") for i in instr),
        ok=ok,
    )


def ctx(cmd_id: int = 1) -> StepContext:
    return StepContext(stamp_ns=1000, cmd_id=cmd_id, frame_seq=3, model="m", latency_ms=12.5)


def md(decision: str = "forward", velocity: str = "low", **kw: object) -> ModelDecision:
    return ModelDecision(reasoning=kw.pop("reasoning", "saw it"), decision=decision, velocity=velocity, **kw)  # type: ignore[arg-type]


def test_plan_progress_replan_then_finish() -> None:
    run = MissionRun(MISSION, Rules(max_replans=1))
    assert run.status == "planning" and run.current_sub_task() is None
    assert run.accept_plan(plan("turn left to the far pillar", "approach it")) == ""
    r = run.on_model(md("left", "medium"), ctx(1))
    assert (r.motion.direction, r.motion.velocity, r.motion.cmd_id) == ("left", "medium", 1)
    assert r.decision.sub_task_index == 0 and r.decision.sub_task == "turn left to the far pillar"
    assert r.decision.latency_ms == 12.5 and r.decision.frame_seq == 3 and r.decision.step == 1
    r = run.on_model(md("hold", sub_task_done=True), ctx(2))
    assert (
        r.decision.sub_task_index == 0 and r.decision.sub_task_done
    )  # the record names the sub-task it closed
    assert run.sub_task_index == 1 and not r.ended and not r.replan_reason
    r = run.on_model(md("forward", sub_task_done=True), ctx(3))
    assert r.replan_reason == "plan_exhausted" and not r.ended and run.plan_exhausted
    assert "done: turn left to the far pillar; approach it" in run.progress_text()
    assert run.accept_plan(plan("approach the pillar")) == ""
    assert run.sub_task_index == 0 and not run.plan_exhausted
    r = run.on_model(md("forward", sub_task_done=True), ctx(4))
    assert (
        r.ended and run.status == "success" and r.motion.direction == "hold"
    )  # replans spent: finish and hold
    assert r.decision.decision == "forward"  # the record keeps what the model said


def test_mission_done_stops_with_hold_and_keeps_answer() -> None:
    run = MissionRun(MISSION, Rules())
    run.fallback_plan()
    assert run.plan_source == "fallback" and run.plan[0].instruction == MISSION.text
    r = run.on_model(md("forward", "high", mission_done=True, answer="B"), ctx())
    assert r.ended and run.status == "success" and run.answer == "B"
    assert (r.motion.direction, r.motion.velocity) == ("hold", "low")
    assert r.decision.mission_done and r.decision.answer == "B"


def test_consecutive_fallbacks_end_the_mission_and_a_good_step_resets_them() -> None:
    run = MissionRun(MISSION, Rules(max_consecutive_fallbacks=3))
    run.fallback_plan()
    for i in range(2):
        r = run.on_failure("model_timeout", ctx(i))
        assert r.decision.fallback and r.decision.fallback_reason == "model_timeout"
        assert r.motion.direction == "hold" and not r.ended
    run.on_model(md("left"), ctx(5))
    assert run.consecutive_fallbacks == 0
    for i in range(3):
        r = run.on_failure("bad_reply_schema", ctx(10 + i))
    assert r.ended and run.status == "failure" and "3 consecutive fallbacks" in run.end_reason
    assert run.fallbacks == 5


def test_invalid_enum_becomes_a_fallback_hold() -> None:
    run = MissionRun(MISSION, Rules())
    run.fallback_plan()
    r = run.on_model(md("sideways"), ctx())
    assert (
        r.decision.fallback and r.decision.fallback_reason == "invalid_reply" and r.motion.direction == "hold"
    )


def test_step_budget_and_time_limit() -> None:
    run = MissionRun(MISSION, Rules(max_steps=2))
    run.fallback_plan()
    assert not run.check_limits(0.0, 0.0)
    run.on_model(md(), ctx(1))
    run.on_model(md(), ctx(2))
    assert run.check_limits(1.0, 0.0) and run.status == "failure" and "step budget" in run.end_reason
    run2 = MissionRun(MISSION, Rules())
    run2.fallback_plan()
    assert run2.check_limits(30.0, 30.0) and "time limit" in run2.end_reason
    assert not run2.check_limits(31.0, 30.0)  # already ended: reported once


def test_sbm_has_no_plan_state() -> None:
    run = MissionRun(MISSION, Rules(mode="sbm"))
    assert run.status == "running" and run.plan_source == "sbm"
    assert run.accept_plan(plan("x")) == "not_needed"
    r = run.on_model(md("left", sub_task_done=True), ctx())
    assert r.decision.sub_task_index == -1 and r.decision.sub_task == "" and r.decision.mode == "sbm"
    assert not r.ended and not r.replan_reason


def test_plans_that_are_not_taken() -> None:
    run = MissionRun(MISSION, Rules())
    assert run.accept_plan(plan("a", mission="another mission")) == "other_mission"
    assert run.accept_plan(plan(ok=False)) == "refused"
    assert run.accept_plan(plan("  ")) == "empty"
    failed = Plan(
        request_id=1, mission=MISSION.text, ok=False, failed=True, refusal="cloud model unavailable"
    )
    assert run.accept_plan(failed) == "failed"  # the planner failed: ask again, not a refusal
    assert run.status == "planning"


def test_sub_task_budget_asks_for_one_replan() -> None:
    run = MissionRun(MISSION, Rules(sub_task_max_steps=2, max_replans=1))
    run.accept_plan(plan("search"))
    assert run.on_model(md(), ctx(1)).replan_reason == ""
    assert run.on_model(md(), ctx(2)).replan_reason == "sub_task_budget"
    assert run.on_model(md(), ctx(3)).replan_reason == ""  # once per sub-task, and replans are spent


def test_decision_record_is_clipped_and_encodes() -> None:
    run = MissionRun(MISSION, Rules())
    run.fallback_plan()
    r = run.on_model(md(reasoning="x" * (MAX_TEXT * 2)), ctx())
    assert len(r.decision.reasoning) <= MAX_TEXT
    assert decode(type(r.decision), encode(r.decision)) == r.decision
    assert len(run.history) == 1 and len(run.history[0]) <= 200


def _jpeg(w: int = 64, h: int = 48) -> bytes:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, : w // 2] = (0, 200, 255)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return bytes(buf.tobytes())


def test_frames_to_jpeg_and_snapshot() -> None:
    f = EnhancedFrame(seq=1, state_seq=5, width=64, height=48, encoding="jpeg", data=_jpeg())
    assert logic.frame_to_jpeg(f) == f.data
    raw = CameraFrame(seq=2, width=8, height=4, encoding="bgr8", data=bytes(8 * 4 * 3))
    out = logic.frame_to_jpeg(raw)
    assert cv2.imdecode(np.frombuffer(out, np.uint8), cv2.IMREAD_COLOR).shape == (4, 8, 3)
    snap = logic.make_snapshot(f, 160, 120, 40)
    img = cv2.imdecode(np.frombuffer(snap, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (120, 160, 3) and len(snap) < 8000


@pytest.mark.parametrize(
    "frame, reason",
    [
        (CameraFrame(seq=1, width=64, height=48, encoding="jpeg", data=b"\xff\xd8garbage"), "undecodable"),
        (CameraFrame(seq=1, width=8, height=4, encoding="bgr8", data=bytes(10)), "shape_mismatch"),
        (CameraFrame(seq=1, width=32, height=48, encoding="jpeg", data=_jpeg()), "shape_mismatch"),
    ],
)
def test_bad_frames_raise_frame_error(frame: CameraFrame, reason: str) -> None:
    with pytest.raises(FrameError) as e:
        logic.frame_to_jpeg(frame)
    assert e.value.reason == reason


def test_pick_frame_and_wanted_seq() -> None:
    frames = [
        EnhancedFrame(seq=i, state_seq=s, width=1, height=1, data=b"x") for i, s in enumerate((0, 5, 10, 15))
    ]
    assert logic.pick_frame(frames, 12).state_seq == 10  # type: ignore[union-attr]
    assert logic.pick_frame(frames, 15).state_seq == 15  # type: ignore[union-attr]
    assert logic.pick_frame(frames[1:], 3) is None
    assert logic.wanted_frame_seq(12, 5, 99) == 10
    assert logic.wanted_frame_seq(12, 0, 4) == 8


def test_state_text_and_backoff() -> None:
    nav = NavState(
        seq=1,
        position_ned_m=(1.0, -2.0, 1.5),
        euler_rad=(0.0, 0.0, 3.14159 / 2),
        velocity_body_mps=(0.3, 0.4, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )
    text = logic.state_text(nav)
    assert (
        "north 1.00 m" in text
        and "east -2.00 m" in text
        and "heading 90.0 deg" in text
        and "0.50 m/s" in text
    )
    assert logic.state_text(None) == "vehicle state unknown"
    assert [logic.backoff_s(i, 1.0, 5.0) for i in range(5)] == [1.0, 2.0, 4.0, 5.0, 5.0]
