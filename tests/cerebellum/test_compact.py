"""The cerebellum over a narrow link: compact plan requests and telemetry, typed plans rendered for the executor."""

from __future__ import annotations

import dataclasses
import typing

from services.cerebellum.config import Rules
from services.cerebellum.logic import Phase
from services.link_emu.profiles import load_profile
from shared.messages import (
    LinkState,
    Mission,
    PlanCompact,
    PlanRequest,
    PlanRequestCompact,
    SubTaskSpec,
    Telemetry,
    TelemetryCompact,
    TelemetryPhase,
)
from shared.mission_spec import Avoid, TargetRef
from shared.plan_text import mission_digest, render
from shared.wire import encode
from tests.cerebellum.rig import MISSION, Rig, says, script

FAR = TargetRef(kind="pillar", rank="farthest")
SPECS = (
    SubTaskSpec(
        action="detour",
        target=FAR,
        done="clear_path",
        distance_cm=60,
        side="right",
        obstacle=Avoid(target=TargetRef(kind="pillar", rank="middle")),
    ),
    SubTaskSpec(action="approach", target=FAR, done="close", distance_cm=80),
)


def link(profile: str) -> LinkState:
    p = load_profile(profile)
    return LinkState(profile=p.name, wide=p.wide, up=p.budget("up"), down=p.budget("down"))


def narrow_rig(**cfg: object) -> Rig:
    rig = Rig.make(script(says("forward"), says("forward", mission_done=True)), **cfg)
    rig.state(0)
    rig.link = link("acoustic_fsk80")
    rig.give(missions=MISSION)
    return rig


def compact_requests(rig: Rig) -> list[PlanRequestCompact]:
    return rig.sent(PlanRequestCompact)


def answer(req: PlanRequestCompact, **kw: object) -> PlanCompact:
    return PlanCompact(request_id=req.request_id, mission_digest=req.mission_digest, **kw)  # type: ignore[arg-type]


def test_a_narrow_link_gets_one_frame_requests_and_the_plan_is_rendered_for_the_executor() -> None:
    rig = narrow_rig(rules=Rules(sub_task_max_steps=1))
    assert rig.poll() is Phase.PLAN_WAIT
    (req,) = compact_requests(rig)
    assert rig.requests == []  # no full request (and so no snapshot) over the modem
    assert req.mission_digest == mission_digest(MISSION.text) and req.reason == "start"
    assert req.mission == MISSION.text  # the shore may not have it yet: the first request carries it
    rig.give(compact_plans=answer(req, sub_tasks=SPECS))
    assert rig.poll() is Phase.PAUSING
    run = rig.m.current
    assert run is not None and run.plan == tuple(render(s) for s in SPECS) and run.plan_source == "cloud"
    rig.drive(Phase.LATENCY)
    assert rig.asks[-1].sub_task == render(SPECS[0])
    assert rig.asks[-1].sub_task.instruction.startswith("Pass the middle pillar on its right side")
    # Once the shore has answered for the mission, a request names it by digest alone: one 32 B frame.
    rig.drive(Phase.EXECUTING)  # the first sub-task took its step budget: a re-plan is asked for
    later = compact_requests(rig)[-1]
    assert later.mission == "" and later.reason == "sub_task_budget"
    assert (
        len(encode(dataclasses.replace(later, stamp_ns=10**12))) <= load_profile("acoustic_fsk80").down_mtu_b
    )


def test_unknown_mission_sends_the_text_again_and_too_large_goes_on_without_a_plan() -> None:
    rig = narrow_rig()
    rig.give(shore_missions=Mission(mission_id=9, text="go to the red buoy"))  # from shore: it has the text
    rig.link = link("acoustic_fsk80")
    rig.poll()
    req = compact_requests(rig)[-1]
    assert req.mission == "" and req.mission_digest == mission_digest("go to the red buoy")
    rig.give(compact_plans=answer(req, status="unknown_mission"))  # a restarted gateway forgot it
    rig.poll()
    again = compact_requests(rig)[-1]
    assert again.request_id > req.request_id and again.mission == "go to the red buoy"
    assert [n.label for n in rig.notes("plans")] == ["unknown_mission"]
    rig.give(compact_plans=answer(again, status="too_large", refusal="900 B, ~140 s over acoustic_fsk80"))
    assert rig.poll() is Phase.PAUSING
    run = rig.m.current
    assert (
        run is not None and run.plan_source == "fallback" and run.plan[0].instruction == "go to the red buoy"
    )
    assert "fallback_too_large_for_link" in [n.label for n in rig.notes("plans")]


def test_a_refused_compact_plan_ends_the_mission_and_another_missions_plan_is_ignored() -> None:
    rig = narrow_rig()
    rig.poll()
    req = compact_requests(rig)[-1]
    rig.give(
        compact_plans=dataclasses.replace(answer(req, sub_tasks=SPECS), mission_digest=req.mission_digest ^ 1)
    )
    assert rig.poll() is Phase.PLAN_WAIT  # not ours
    rig.give(compact_plans=answer(req, status="refused", refusal="no such pillar"))
    assert rig.poll() is Phase.DONE
    run = rig.m.current
    assert run is not None and run.status == "failure" and "no such pillar" in run.end_reason


def test_a_wide_link_or_none_known_keeps_the_full_forms_and_telemetry_follows_the_link() -> None:
    wide = Rig.make(telemetry_period_s=1.0)
    wide.state(0)
    wide.link = link("surface_wifi")
    wide.give(missions=MISSION)
    wide.poll()
    assert len(wide.requests) == 1 and wide.requests[0].snapshot and compact_requests(wide) == []
    assert wide.sent(Telemetry) and not wide.sent(TelemetryCompact)
    narrow = narrow_rig(telemetry_compact_period_s=30.0)
    narrow.poll()
    (tel,) = narrow.sent(TelemetryCompact)
    assert (
        tel.phase == "plan_wait"
        and tel.run == "planning"
        and tel.executor_ok
        and tel.position_ned_dm == (1, 0, 15)
    )
    assert (
        len(
            encode(
                dataclasses.replace(
                    tel, stamp_ns=10**12, step=120, yaw_deg=-170, position_ned_dm=(-250, 310, 45)
                )
            )
        )
        <= 32
    )
    for _ in range(10):
        narrow.state()
        narrow.poll()
    assert len(narrow.sent(TelemetryCompact)) == 1  # its own, slower period
    forced = Rig.make(uplink_form="compact")
    forced.state(0)
    forced.give(missions=MISSION)
    forced.poll()
    assert compact_requests(forced) and not forced.requests


def test_telemetry_phases_name_the_step_machines_phases() -> None:
    assert set(typing.get_args(TelemetryPhase)) == {p.value for p in Phase}
    assert PlanRequest.SCHEMA != PlanRequestCompact.SCHEMA
