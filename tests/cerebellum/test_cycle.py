"""The cerebellum's step cycle as a pure machine: inputs and clocks in, actions out.

No bus, no HTTP, no sleeps: the test plays the simulator, the MPC and the model (tests/cerebellum/
rig.py), moves the sim clock and a fake wall clock, and reads what the machine said to do.
"""

from __future__ import annotations

import dataclasses

import pytest

from services.cerebellum.config import Rules
from services.cerebellum.logic import CMD_ID_GAP, Answer, AskModel, Inputs, Phase
from shared.messages import ClockHold, Mission, Plan, SubTask, Telemetry, VehicleStatus
from shared.messages import SimClock as SimClockMsg
from tests.cerebellum.rig import MISSION, Rig, plan_for, says, script

OUTAGE = Answer(
    failure="model_http", unreachable="HTTP 500 from http://127.0.0.1:8100/v1", model="m", latency_ms=5.0
)


def started(rig: Rig, mission: Mission = MISSION) -> None:
    rig.state(0)
    rig.give(missions=mission)


def with_plan(rig: Rig, *instructions: str) -> None:
    started(rig)
    assert rig.poll() is Phase.PLAN_WAIT
    rig.give(plans=plan_for(rig.requests[-1], *instructions))
    assert rig.poll() is Phase.PAUSING  # taken: the first step starts


def test_dbm_cycle_plan_steps_closure() -> None:
    rig = Rig.make(
        script(
            says("left", "medium", reasoning="far pillar on the left"),
            says("hold", sub_task_done=True, reasoning="facing it"),
            says("forward", "high", mission_done=True, reasoning="at the pillar"),
        )
    )
    started(rig)
    assert rig.poll() is Phase.PLAN_WAIT
    reqs = rig.requests
    assert len(reqs) == 1 and reqs[0].mission == MISSION.text and reqs[0].reason == "start"
    assert (reqs[0].snapshot_width, reqs[0].snapshot_height) == (160, 120) and 0 < len(
        reqs[0].snapshot
    ) < 10_000
    assert rig.motions[-1].direction == "hold"  # holds station while the plan is on its way
    assert rig.poll() is Phase.PLAN_WAIT  # no plan yet: keeps waiting
    rig.give(plans=plan_for(reqs[0], "turn to the far pillar", "go to it"))
    assert rig.poll() is Phase.PAUSING  # plan taken, clock held
    assert rig.poll() is Phase.LATENCY  # the ack came: model asked, clock released
    holds = [h.hold for h in rig.holds]
    assert holds.count(True) == 1 and holds[holds.index(True) + 1] is False
    assert rig.decisions == []  # think latency not charged yet
    rig.clock.advance(400_000_000)
    assert rig.poll() is Phase.LATENCY
    rig.clock.advance(100_000_000)
    rig.drive(Phase.DONE)
    ds = rig.decisions
    assert [d.decision for d in ds] == ["left", "hold", "forward"]
    assert [d.sub_task_index for d in ds] == [0, 0, 1] and [d.step for d in ds] == [1, 2, 3]
    assert ds[0].sub_task == "turn to the far pillar" and ds[2].mission_done
    assert all(
        d.model == "scripted" and d.latency_ms == 40.0 and not d.fallback and d.frame_seq >= 0 for d in ds
    )
    moves = [m for m in rig.motions if m.cmd_id in {d.cmd_id for d in ds}]
    assert [(m.direction, m.velocity) for m in moves] == [
        ("left", "medium"),
        ("hold", "low"),
        ("hold", "low"),
    ]
    assert rig.motions[-1].direction == "hold"  # the final stop
    assert rig.m.current is not None and rig.m.current.status == "success"
    assert not rig.m.holding_clock and rig.holds[-1].hold is False
    assert (
        rig.asks[0].sub_task == SubTask(instruction="turn to the far pillar")
        and "depth 1.50 m" in rig.asks[0].state_text
    )
    assert rig.asks[0].image_jpeg[:2] == b"\xff\xd8"
    # The mission's state went out on every change: running (sub-task 0, then 1), then success.
    assert [(s.status, s.sub_task_index) for s in rig.statuses] == [
        ("running", 0),
        ("running", 1),
        ("success", 1),
    ]
    assert rig.statuses[-1].reason == "the model closed the mission" and rig.statuses[-1].step == 3


def test_frame_is_the_newest_rendered_at_or_before_the_paused_step() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"))
    rig.state(1)
    rig.poll()  # no mission yet: frames are kept
    rig.give(missions=MISSION)
    rig.seq = 3
    rig.state(None)
    rig.give(frames=rig.frame(state_seq=9, seq=50))  # from the future of the paused step
    assert rig.poll() is Phase.PAUSING
    assert rig.poll() is Phase.LATENCY
    rig.clock.advance(500_000_000)
    rig.poll()
    d = rig.decisions[0]
    assert d.frame_seq == 1 and d.mode == "sbm" and d.sub_task_index == -1
    assert rig.requests == []


def test_plan_timeout_falls_back_to_the_mission_as_one_sub_task() -> None:
    rig = Rig.make(script(says("right")), plan_timeout_s=10.0, plan_retry_s=2.0, plan_retry_max_s=4.0)
    started(rig)
    for _ in range(9):
        assert rig.poll() is Phase.PLAN_WAIT
        rig.clock.advance(1_000_000_000)
    # requests at 0 s, 2 s, 6 s (backoff 2, 4, 4 ...): re-sent while the link is down
    assert [r.reason for r in rig.requests] == ["start", "retry", "retry"]
    assert len([m for m in rig.motions if m.direction == "hold"]) >= 8  # station keeping refreshed
    rig.clock.advance(1_000_000_000)
    assert rig.poll() is Phase.PAUSING
    assert rig.m.current is not None and rig.m.current.plan_source == "fallback"
    rig.poll()
    rig.clock.advance(500_000_000)
    rig.poll()
    d = rig.decisions[0]
    assert d.sub_task == MISSION.text and d.decision == "right" and not d.fallback
    # the link came back: a late answer to one of the requests still replaces the fallback
    rig.give(plans=Plan(request_id=2, mission=MISSION.text, sub_tasks=(SubTask(instruction="a"),)))
    rig.poll()
    assert rig.m.current.plan_source == "cloud" and rig.m.current.plan[0].instruction == "a"


def test_exhausted_plan_asks_for_a_new_one_and_holds_meanwhile() -> None:
    rig = Rig.make(script(says("forward", sub_task_done=True), says("left")))
    with_plan(rig, "a")
    rig.drive(Phase.PLAN_WAIT)
    assert rig.poll() is Phase.PLAN_WAIT
    reqs = rig.requests
    assert [r.reason for r in reqs] == ["start", "plan_exhausted"] and "done: a" in reqs[1].progress
    rig.give(plans=plan_for(reqs[0], "a"))
    assert rig.poll() is Phase.PLAN_WAIT  # the re-sent first answer is not the new plan
    rig.give(plans=plan_for(reqs[1], "b"))
    rig.drive(Phase.READY)
    assert rig.decisions[-1].sub_task == "b" and rig.decisions[-1].decision == "left"


@pytest.mark.parametrize(
    "refusal, ok, subs, reason",
    [
        (
            "I cannot tell what to look for",
            False,
            (),
            "the planner refused the mission: I cannot tell what to look for",
        ),
        ("", True, (SubTask(instruction="   "),), "the planner returned no usable sub-tasks"),
    ],
)
def test_a_refused_or_empty_plan_ends_the_mission_at_once(
    refusal: str, ok: bool, subs: tuple[SubTask, ...], reason: str
) -> None:
    rig = Rig.make()
    started(rig)
    rig.poll()
    rid = rig.requests[0].request_id
    rig.give(plans=Plan(request_id=rid, mission=MISSION.text, ok=ok, refusal=refusal, sub_tasks=subs))
    assert rig.poll() is Phase.DONE
    assert rig.decisions == [] and rig.asks == []  # never run blind
    assert rig.statuses[-1].status == "failure" and rig.statuses[-1].reason == reason
    assert rig.motions[-1].direction == "hold" and rig.holds[-1].hold is False
    rig.give(plans=Plan(request_id=rid, mission=MISSION.text, sub_tasks=(SubTask(instruction="x"),)))
    assert rig.poll() is Phase.DONE and rig.m.current is not None and rig.m.current.plan == ()


def test_garbage_model_replies_become_counted_hold_fallbacks() -> None:
    rig = Rig.make(
        script(Answer(failure="bad_reply_schema", model="m")), rules=Rules(max_consecutive_fallbacks=3)
    )
    with_plan(rig, "go")
    rig.drive(Phase.DONE, advance_s=0.5)
    ds = rig.decisions
    assert [d.fallback for d in ds] == [True] * 3 and all(d.decision == "hold" for d in ds)
    assert ds[0].fallback_reason == "bad_reply_schema" and ds[0].reasoning == "safe hold: bad_reply_schema"
    assert rig.m.current is not None and rig.m.current.status == "failure"
    assert rig.statuses[-1].reason == "3 consecutive fallbacks (last: bad_reply_schema)"
    assert {m.direction for m in rig.motions} == {"hold"}


def test_an_unreachable_executor_is_retried_with_backoff_then_ends_the_mission_with_its_reason() -> None:
    rig = Rig.make(
        script(OUTAGE),
        brain_retry_s=1.0,
        brain_retry_max_s=8.0,
        brain_outage_abort_s=30.0,
        rules=Rules(max_consecutive_fallbacks=2),
    )
    with_plan(rig, "go")
    t0 = rig.clock.now_ns()
    rig.drive(Phase.DONE, max_polls=5000, advance_s=0.1)
    asked_at_s = [(d.stamp_ns - t0) / 1e9 for d in rig.decisions]
    # One try a step at first, then 1, 2, 4, 8, 8 s apart: never the consecutive-fallback limit (2).
    gaps = [b - a for a, b in zip(asked_at_s, asked_at_s[1:], strict=False)]
    assert len(asked_at_s) >= 4 and all(b >= a - 0.2 for a, b in zip(gaps, gaps[1:], strict=False))
    assert max(gaps) >= 7.5 and all(d.fallback and d.fallback_reason == "model_http" for d in rig.decisions)
    end = rig.statuses[-1]
    assert end.status == "failure"
    assert (
        end.reason.startswith("executor model unreachable for 3")
        and "HTTP 500 from http://127.0.0.1:8100/v1" in end.reason
    )
    assert 30.0 <= (rig.clock.now_ns() - t0) / 1e9 <= 40.0
    assert {m.direction for m in rig.motions} == {"hold"}
    waits = [n for n in rig.notes() if n.msg == "mission ended"]
    assert len(waits) == 1


def test_a_model_that_comes_back_ends_the_outage() -> None:
    answers = [OUTAGE, OUTAGE, OUTAGE] + [says("left")] * 3 + [OUTAGE] * 3 + [says("right")]
    rig = Rig.make(script(*answers), brain_outage_abort_s=12.0)
    with_plan(rig, "go")
    for _ in range(3000):
        rig.poll()
        if len(rig.decisions) >= len(answers):
            break
        if not rig.m.holding_clock:
            rig.state(rig.seq + 1 if (rig.seq + 1) % 5 == 0 else None)
            rig.clock.advance(100_000_000)
    assert [d.decision for d in rig.decisions][: len(answers)] == ["hold"] * 3 + ["left"] * 3 + [
        "hold"
    ] * 3 + ["right"]
    assert rig.m.current is not None and not rig.m.current.ended  # two outages of ~7 s, each under 12 s


def test_a_failing_planner_is_asked_again_then_ends_the_mission_with_its_reason() -> None:
    rig = Rig.make(brain_outage_abort_s=30.0, plan_retry_s=50.0, plan_retry_max_s=50.0, plan_timeout_s=200.0)
    started(rig)
    rig.poll()
    why = "cloud model unavailable: HTTP 500 from http://127.0.0.1:8100/v1"
    t0 = rig.clock.now_ns()
    while rig.poll() is Phase.PLAN_WAIT:
        for r in rig.requests[len(rig.notes("plans")) :]:
            rig.give(
                plans=Plan(request_id=r.request_id, mission=r.mission, ok=False, failed=True, refusal=why)
            )
        rig.clock.advance(250_000_000)
        assert rig.clock.now_ns() - t0 < 40e9
    assert rig.m.phase is Phase.DONE and rig.decisions == []
    # Asked again after 1, 2, 4, 8, 8 ... s (not the link's 50 s): the answers came back, the link works.
    assert len(rig.requests) >= 5
    assert rig.statuses[-1].status == "failure"
    assert (
        rig.statuses[-1].reason.startswith("planner model unreachable for 3")
        and why in rig.statuses[-1].reason
    )


def test_bad_and_missing_frames_wait_on_the_wall_clock_then_hold() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"), frame_wait_s=1.0)
    rig.give(missions=MISSION)
    rig.state(1, data=b"\xff\xd8 not a jpeg")  # rejected and counted, never used
    assert rig.poll() is Phase.PAUSING
    assert rig.poll() is Phase.FRAME_WAIT
    assert [r.reason for r in rig.rejected] == [
        "undecodable"
    ]  # looked like a JPEG; did not decode when picked
    rig.wall.advance(0.5)
    assert rig.poll() is Phase.FRAME_WAIT  # nothing usable: waits frame_wait_s of wall time ...
    rig.wall.advance(0.6)
    assert rig.poll() is Phase.LATENCY
    rig.clock.advance(500_000_000)
    rig.poll()
    d = rig.decisions[0]
    assert d.fallback and d.fallback_reason == "no_frame" and d.decision == "hold"  # ... then holds
    assert rig.asks == []


def test_a_late_pause_ack_sets_the_paused_step() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"), ack=False, pause_ack_timeout_s=30.0)
    for k in range(12):
        rig.state(k if k % 5 == 0 else None)
        rig.poll()  # frames are latest-only on the bus: the cerebellum keeps its own short history
    rig.give(missions=MISSION)
    assert rig.poll() is Phase.PAUSING and rig.holds[-1].hold
    rig.wall.advance(29.0)
    assert rig.poll() is Phase.PAUSING
    rig.ack_late(SimClockMsg(step=7, mode="lockstep", paused=True))
    assert rig.poll() is Phase.LATENCY and rig.m.paused_step == 7
    rig.clock.advance(500_000_000)
    rig.poll()
    assert rig.decisions[0].frame_seq == 6  # the frame rendered at state 5 (seq 6 here)


def test_missing_pause_ack_is_counted_and_the_step_goes_on() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"), ack=False, pause_ack_timeout_s=5.0)
    started(rig)
    assert rig.poll() is Phase.PAUSING
    rig.wall.advance(4.9)
    assert rig.poll() is Phase.PAUSING
    rig.wall.advance(0.2)
    assert rig.poll() is Phase.LATENCY and not rig.m.holding_clock
    assert len(rig.notes("pause_timeouts")) == 1


def test_motion_timeout_and_max_steps() -> None:
    rig = Rig.make(answer_motion=False, rules=Rules(mode="sbm", max_steps=2), motion_timeout_s=2.0)
    started(rig)
    for _ in range(2):
        rig.poll()
        rig.poll()
        rig.clock.advance(500_000_000)
        assert rig.poll() is Phase.EXECUTING
        rig.clock.advance(1_000_000_000)
        assert rig.poll() is Phase.EXECUTING  # no status yet
        rig.clock.advance(1_000_000_000)
        assert rig.poll() is Phase.READY  # given up on, counted
    assert (
        rig.poll() is Phase.DONE and rig.m.current is not None and "step budget" in rig.m.current.end_reason
    )
    assert len(rig.decisions) == 2 and len(rig.notes("motion_timeouts")) == 2


def test_new_mission_replaces_the_running_one_and_telemetry_goes_up() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"), telemetry_period_s=1.0)
    started(rig)
    rig.poll()
    rig.give(missions=dataclasses.replace(MISSION, mission_id=8, text="find the red buoy"))
    rig.poll()
    assert rig.m.current is not None and rig.m.current.mission.text == "find the red buoy"
    tel = rig.sent(Telemetry)
    assert tel and tel[0].position_ned_m[0] == pytest.approx(0.1)
    assert [(s.mission_id, s.status) for s in rig.statuses] == [
        (7, "running"),
        (7, "failure"),
        (8, "running"),
    ]
    assert rig.statuses[1].reason == "replaced by mission 8"


def test_the_same_mission_again_is_not_a_new_one() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"))
    started(rig)
    rig.drive(Phase.READY)
    rig.give(missions=MISSION)
    rig.poll()
    assert rig.m.current is not None and not rig.m.current.ended and rig.m.current.steps >= 1
    assert [n.label for n in rig.notes("state_events")] == ["duplicate_mission"]


def test_mission_text_is_normalised_where_it_enters() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"))
    started(rig, Mission(mission_id=3, text="go to the\nbuoy\x1b[2J\x07 \u202enow"))
    rig.drive(Phase.READY)
    assert rig.m.current is not None and rig.m.current.mission.text == "go to the buoy now"
    assert rig.asks[0].mission == "go to the buoy now"
    empty = Rig.make(rules=Rules(mode="sbm"))
    started(empty, Mission(mission_id=4, text="\x1b\x07\u202e \n"))
    assert empty.poll() is Phase.DONE and empty.statuses[-1].status == "failure"
    assert "empty" in empty.statuses[-1].reason and empty.asks == []


def test_realtime_mode_never_holds_the_clock_and_releases_the_start_once() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"), lockstep=False)
    started(rig)
    assert rig.poll() is Phase.LATENCY
    rig.clock.advance(500_000_000)
    rig.poll()
    assert rig.decisions[0].decision == "forward" and not rig.decisions[0].fallback
    # The simulator waits at step 0 for the mission (start_held_by): one release, no hold ever.
    assert [(h.hold, h.reason) for h in rig.holds] == [(False, "new mission")]
    rig.drive(Phase.LATENCY)
    rig.clock.advance(500_000_000)
    rig.poll()
    assert len(rig.decisions) == 2 and [h.hold for h in rig.holds] == [False]


def test_realtime_dbm_start_releases_the_simulator_with_the_first_plan_request() -> None:
    """Sim time (and the surfacing window) starts when the first request, with its snapshot, goes out."""
    rig = Rig.make(
        lockstep=False, link_participant="link_emu", snapshot_wait_s=2.0, uplink_form="full"
    )  # no link state here
    rig.give(missions=MISSION)
    assert rig.poll() is Phase.PLAN_WAIT
    assert rig.requests == [] and rig.holds == [] and rig.m.holding_clock  # waits for a frame to show
    rig.wall.advance(5.0)  # the clock stands still meanwhile (the simulator waits at step 0)
    assert rig.poll() is Phase.PLAN_WAIT and rig.requests == []
    rig.state(0)  # the step-0 frame arrives
    assert rig.poll() is Phase.PLAN_WAIT
    assert len(rig.requests) == 1 and len(rig.requests[0].snapshot) > 0
    assert [(h.participant, h.hold) for h in rig.holds] == [("cerebellum", False)]  # never held for the link
    assert not rig.m.holding_clock


def test_realtime_step_takes_a_frame_rendered_after_it_started() -> None:
    """Under load the camera renders the newest state, not each decimation step: a view rendered after
    the step began is fresh (the vehicle holds still while it decides), not waited past."""
    rig = Rig.make(rules=Rules(mode="sbm"), lockstep=False, frame_decimation_steps=5, frame_wait_s=2.0)
    rig.state(1)
    rig.give(missions=MISSION)
    rig.seq = 12
    rig.state(None)  # step 13 starts; the frame of step 10 was never rendered (skipped under load)
    assert rig.poll() is Phase.FRAME_WAIT
    rig.give(frames=rig.frame(state_seq=14, seq=60))  # rendered from the state after the step began
    assert rig.poll() is Phase.LATENCY
    assert rig.asks[-1].frame_seq == 60 and rig.notes("stale_frames") == []


def test_realtime_think_latency_is_a_floor_not_an_extra_wait() -> None:
    """In real time the model's own time passes on the clock: a slow answer goes out at once; a fast
    one waits until think_latency_s after the step started."""

    def slow(q: AskModel) -> Answer:
        rig.clock.advance(800_000_000)  # 0.8 s of real time in the model call
        return says("left")

    rig = Rig.make(slow, rules=Rules(mode="sbm"), lockstep=False)
    started(rig)
    rig.poll()  # asked and answered
    assert [d.decision for d in rig.decisions] == ["left"]  # 0.8 s > 0.5 s: nothing more to wait
    fast = Rig.make(rules=Rules(mode="sbm"), lockstep=False)
    started(fast)
    assert fast.poll() is Phase.LATENCY
    fast.clock.advance(499_000_000)
    assert fast.poll() is Phase.LATENCY and fast.decisions == []
    fast.clock.advance(1_000_000)
    fast.poll()
    assert len(fast.decisions) == 1


def test_a_corrupt_newest_frame_is_skipped_for_the_last_good_one() -> None:
    rig = Rig.make(rules=Rules(mode="sbm"))
    rig.state(1)
    rig.poll()
    rig.state(2, data=b"\xff\xd8\xff\xe0 truncated")  # looks like a JPEG, does not decode
    rig.poll()
    rig.state(None)
    rig.give(frames=rig.frame(3, data=b"PNG?", seq=9))
    rig.give(missions=MISSION)
    assert rig.poll() is Phase.PAUSING
    assert rig.poll() is Phase.LATENCY
    assert len(rig.rejected) == 2  # the non-JPEG on arrival, the corrupt one when picked
    rig.clock.advance(500_000_000)
    rig.poll()
    assert rig.decisions[0].frame_seq == 1 and not rig.decisions[0].fallback


def test_the_state_to_keep_and_a_resume_that_continues_the_step_numbers() -> None:
    rig = Rig.make(
        script(says("left"), says("hold", sub_task_done=True), says("forward")), state_dir="unused"
    )
    with_plan(rig, "turn", "go")
    for _ in range(3):
        rig.drive(Phase.READY)
        rig.poll()
    saved = rig.saves[-1].state
    assert saved.steps == len(rig.decisions) >= 2 and saved.plan == rig.m.current.plan  # type: ignore[union-attr]
    assert saved.sub_task_index == 1 and saved.cmd_id == rig.m.cmd_id and saved.request_id == 1
    # A new process: a new machine with the saved state, the world going on where it was.
    again = Rig.make(script(says("forward", mission_done=True)), state_dir="unused")
    again.seq, again.clock = rig.seq, rig.clock
    again.m.clock = rig.clock
    assert again.m.resume(saved)
    assert again.poll() is Phase.RESUMING  # time runs (the clock is released) until a fresh frame is there
    assert again.holds[-1].hold is False and again.motions[-1].direction == "hold"
    assert again.motions[-1].cmd_id > saved.cmd_id + CMD_ID_GAP - 1
    again.drive(Phase.DONE)
    d = again.decisions[0]
    assert d.step == saved.steps + 1 and d.sub_task_index == 1 and d.sub_task == "go"
    assert again.requests == []  # no new plan was needed
    assert again.statuses[-1].status == "success" and again.statuses[-1].step == saved.steps + 1
    # A state of another stack, of another mode or of an ended mission is not taken up.
    assert not again.m.resume(dataclasses.replace(saved, identity="auv9/"))
    assert not again.m.resume(dataclasses.replace(saved, mode="sbm"))
    assert not again.m.resume(dataclasses.replace(saved, status="success"))


def test_a_resume_while_waiting_for_a_plan_takes_the_answer_to_the_request_sent_before() -> None:
    rig = Rig.make(state_dir="unused")
    started(rig)
    rig.poll()
    saved = rig.saves[-1].state
    assert saved.waiting_for_plan and saved.pending_request == 1
    again = Rig.make(state_dir="unused")
    assert again.m.resume(saved)
    again.state(1)
    again.poll()
    assert again.poll() is Phase.PLAN_WAIT
    again.give(plans=Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="go"),)))
    again.drive(Phase.READY)
    assert again.decisions[0].sub_task == "go" and again.decisions[0].step == 1


def test_answer_only_after_a_question_and_poll_not_while_thinking() -> None:
    rig = Rig.make()
    with pytest.raises(RuntimeError):
        rig.m.answer(says())
    questions: list[AskModel] = []

    def model(q: AskModel) -> Answer:
        questions.append(q)
        with pytest.raises(RuntimeError):
            rig.m.poll(Inputs())
        return says()

    rig.model = model
    with_plan(rig, "go")
    rig.drive(Phase.LATENCY)
    assert len(questions) == 1


def test_holds_are_built_with_the_lockstep_protocol() -> None:
    rig = Rig.make(link_participant="link_emu")
    started(rig)
    rig.poll()
    assert all(isinstance(h, ClockHold) and h.participant in ("cerebellum", "link_emu") for h in rig.holds)
    assert any(h.participant == "link_emu" and h.hold and h.reason == "uplink message" for h in rig.holds)


def test_a_plan_that_starts_no_step_lets_the_clock_run() -> None:
    """In lockstep the link holds the clock for the cerebellum with each delivery: a failed plan (to be
    asked again later, in sim time) must release it, or the simulator stands still for ever."""
    rig = Rig.make()
    started(rig)
    rig.poll()
    n = len(rig.holds)
    rig.give(
        plans=Plan(
            request_id=1,
            mission=MISSION.text,
            ok=False,
            failed=True,
            refusal="cloud model gave no valid plan (schema)",
        )
    )
    assert rig.poll() is Phase.PLAN_WAIT
    assert (False, "plan handled") in [(h.hold, h.reason) for h in rig.holds[n:]]


def test_lockstep_asks_the_camera_for_the_frame_it_will_decide_on() -> None:
    from shared.messages import FrameRequest

    rig = Rig.make(
        rules=Rules(mode="sbm"), frame_decimation_steps=5, frame_wait_s=2.0, frame_request_resend_s=0.5
    )
    rig.state(None)
    rig.give(missions=MISSION)
    for _ in range(6):
        rig.state(None)  # at step 7: no frame rendered (an on-demand camera renders nothing unasked)
    assert rig.poll() is Phase.PAUSING
    assert rig.poll() is Phase.FRAME_WAIT  # the ack: paused at step 7
    # No frame has arrived yet: the wanted one may have been published before we listened, so the
    # first request asks for a re-send (attempt 1).
    assert [(r.state_seq, r.max_state_seq, r.attempt) for r in rig.sent(FrameRequest)] == [(5, 7, 1)]
    assert rig.poll() is Phase.FRAME_WAIT
    assert len(rig.sent(FrameRequest)) == 1  # not again within frame_request_resend_s
    rig.wall.advance(0.6)
    assert rig.poll() is Phase.FRAME_WAIT
    assert [r.attempt for r in rig.sent(FrameRequest)] == [1, 2]  # asked again (a camera that restarted)
    rig.give(frames=rig.frame(state_seq=5))
    assert rig.poll() is Phase.LATENCY  # the asked-for frame came: decided on it
    assert rig.asks[-1].frame_seq >= 0


def test_once_frames_arrive_a_new_frame_request_is_a_first_attempt() -> None:
    from shared.messages import FrameRequest

    rig = Rig.make(
        rules=Rules(mode="sbm"), frame_decimation_steps=5, frame_wait_s=2.0, frame_request_resend_s=0.5
    )
    rig.state(None)
    rig.give(frames=rig.frame(state_seq=0))  # the camera's frame of step 0 reached us
    rig.give(missions=MISSION)
    for _ in range(6):
        rig.state(None)
    assert rig.poll() is Phase.PAUSING
    assert rig.poll() is Phase.FRAME_WAIT
    # A frame came before: had the wanted one been published, it would have come too (attempt 0, so a
    # camera that already published it does not publish it twice).
    assert [(r.state_seq, r.max_state_seq, r.attempt) for r in rig.sent(FrameRequest)] == [(5, 7, 0)]


def test_the_first_plan_request_asks_for_its_snapshot() -> None:
    from shared.messages import FrameRequest

    # uplink_form "full": no wait for the link state (which form to send), only for the snapshot.
    rig = Rig.make(frame_decimation_steps=5, snapshot_wait_s=2.0, uplink_form="full")
    rig.state(None)  # step 1, no frame yet
    rig.give(missions=MISSION)
    assert rig.poll() is Phase.PLAN_WAIT
    assert rig.requests == []  # waiting for the snapshot
    assert [(r.state_seq, r.max_state_seq) for r in rig.sent(FrameRequest)] == [(0, 1)]
    rig.give(frames=rig.frame(state_seq=0))
    assert rig.poll() is Phase.PLAN_WAIT
    assert len(rig.requests) == 1 and len(rig.requests[0].snapshot) > 0


def test_a_real_vehicle_gets_no_step_before_its_preflight_passed() -> None:
    """Through a bridge the first motion went out while ArduSub was still being armed: the MPC counted it
    done, the vehicle had not moved, and the plan drifted. Steps now wait for `ready_for_mission`."""
    rig = Rig.make(rules=Rules(mode="sbm"), lockstep=False, wait_for_vehicle=True)
    started(rig)
    rig.vehicle = VehicleStatus(mode="MANUAL", armed=False)  # the bridge's preflight is running
    for _ in range(5):
        rig.state(rig.seq + 1)
        rig.wall.advance(0.5)
        assert rig.poll() is Phase.READY
    assert rig.motions == [] and rig.asks == []
    assert [n.msg for n in rig.notes()].count("waiting for the vehicle's preflight") == 1
    rig.vehicle = VehicleStatus(mode="ALT_HOLD", armed=True, ready_for_mission=True)
    rig.state(rig.seq + 1)
    assert rig.poll() is Phase.LATENCY and len(rig.asks) == 1
    assert "vehicle ready; steps go on" in [n.msg for n in rig.notes()]
    rig.clock.advance(500_000_000)
    rig.poll()
    assert [d.decision for d in rig.decisions] == ["forward"]


def test_a_vehicle_that_never_gets_ready_ends_the_mission_with_the_reason() -> None:
    rig = Rig.make(
        rules=Rules(mode="sbm"), lockstep=False, wait_for_vehicle=True, vehicle_ready_timeout_s=10.0
    )
    started(rig)
    rig.vehicle = VehicleStatus(mode="MANUAL", error="COMMAND_ACK MAV_CMD_COMPONENT_ARM_DISARM: DENIED")
    assert rig.poll() is Phase.READY
    rig.wall.advance(9.9)
    assert rig.poll() is Phase.READY and rig.statuses[-1].status == "running"
    rig.wall.advance(0.2)
    assert rig.poll() is Phase.DONE
    assert rig.statuses[-1].status == "failure" and "DENIED" in rig.statuses[-1].reason
    assert (
        "vehicle not ready for the mission after 10 s" in rig.statuses[-1].reason
        and rig.motions[-1].direction == "hold"
    )
