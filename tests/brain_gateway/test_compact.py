"""The gateway over a narrow link: the plan's form by the link state, the deadline, compact requests."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from services.brain_gateway import logic
from services.brain_gateway.service import FORMS, NOT_SENT, BrainGateway, BrainGatewayConfig
from services.heuristic_vlm.app import App
from services.link_emu.profiles import load_profile
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import (
    LinkState,
    Mission,
    Plan,
    PlanCompact,
    PlanRequest,
    PlanRequestCompact,
    SubTask,
    SubTaskSpec,
)
from shared.mission_spec import TargetRef
from shared.plan_text import mission_digest
from shared.vlm.brains import Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig
from shared.wire import encode
from tests.cerebellum.chat_server import ChatServer, plan_json

CASE = "Go to the farthest pillar while avoiding the middle one."


def link_state(profile: str) -> LinkState:
    p = load_profile(profile)
    return LinkState(profile=p.name, wide=p.wide, up=p.budget("up"), down=p.budget("down"))


def count(counter: object, label: str) -> float:
    return counter.labels(label)._value.get()  # type: ignore[attr-defined]


_made: list[tuple[BrainGateway, VlmClient | None]] = []


@pytest.fixture(autouse=True)
def _close() -> Iterator[None]:
    yield
    while _made:
        gw, client = _made.pop()
        gw.close()
        if client is not None:
            client.close()


def embedded(**kw: object) -> tuple[BrainGateway, MemoryBus]:
    """The gateway with the embedded cloud brain over its HTTP API (WSGI), which gives typed sub-tasks."""
    bus = MemoryBus()
    cfg = BrainGatewayConfig(vlm=VlmConfig(base_url="http://embedded.invalid/v1", retries=0), **kw)  # type: ignore[arg-type]
    client = VlmClient(cfg.vlm, transport=httpx.WSGITransport(app=App()), env={})
    gw = BrainGateway(cfg, bus, WallClock(), planner=Planner(client))
    _made.append((gw, client))
    return gw, bus


def scripted(url: str, **kw: object) -> tuple[BrainGateway, MemoryBus]:
    bus = MemoryBus()
    cfg = BrainGatewayConfig(
        vlm=VlmConfig(base_url=url, retries=0, timeout_s=5.0, connect_timeout_s=1.0), **kw
    )  # type: ignore[arg-type]
    gw = BrainGateway(cfg, bus, WallClock())
    _made.append((gw, None))
    return gw, bus


def test_a_narrow_link_gets_the_compact_plan_and_the_prose_stays_on_shore() -> None:
    gw, bus = embedded()
    bus.publish(keys.SHORE_LINK_STATE, link_state("acoustic_fsk80"))
    before = count(FORMS, "compact")
    bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=1, mission=CASE))
    assert gw.poll()
    assert bus.sent_on(keys.SHORE_PLAN) == []
    (c,) = bus.sent_on(keys.SHORE_PLAN_COMPACT)
    assert c.status == "ok" and c.request_id == 1 and c.mission_digest == mission_digest(CASE)
    assert [s.action for s in c.sub_tasks] == ["locate", "detour", "approach"]
    (record,) = bus.sent_on(keys.SHORE_PLAN_RECORD)
    assert record.ok and "farthest pillar" in record.reasoning and len(record.sub_tasks) == 3
    assert gw.last_plan_bytes == len(encode(c)) <= 128 and count(FORMS, "compact") - before == 1
    # The vehicle surfaces: the same request again gets the full plan, from the cache, over the radio.
    bus.publish(keys.SHORE_LINK_STATE, link_state("surface_wifi"))
    bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=1, mission=CASE))
    gw.poll()
    (full,) = bus.sent_on(keys.SHORE_PLAN)
    assert full.reasoning and [s.instruction for s in full.sub_tasks] == [
        s.instruction for s in record.sub_tasks
    ]


def test_compact_requests_name_the_mission_by_digest_once_the_shore_has_its_text() -> None:
    gw, bus = embedded()
    bus.publish(keys.SHORE_LINK_STATE, link_state("acoustic_m64"))
    digest = mission_digest(CASE)
    before = count(NOT_SENT, "unknown_mission")
    bus.publish(keys.SHORE_PLAN_REQUEST_COMPACT, PlanRequestCompact(request_id=1, mission_digest=digest))
    gw.poll()
    assert bus.sent_on(keys.SHORE_PLAN_COMPACT)[-1].status == "unknown_mission"
    assert count(NOT_SENT, "unknown_mission") - before == 1
    # A text that does not match its digest (a corrupted frame) is not taken either.
    bus.publish(
        keys.SHORE_PLAN_REQUEST_COMPACT, PlanRequestCompact(request_id=2, mission_digest=digest, mission="go")
    )
    gw.poll()
    assert bus.sent_on(keys.SHORE_PLAN_COMPACT)[-1].status == "unknown_mission"
    bus.publish(
        keys.SHORE_PLAN_REQUEST_COMPACT, PlanRequestCompact(request_id=3, mission_digest=digest, mission=CASE)
    )
    gw.poll()
    assert bus.sent_on(keys.SHORE_PLAN_COMPACT)[-1].status == "ok"
    bus.publish(
        keys.SHORE_PLAN_REQUEST_COMPACT,
        PlanRequestCompact(
            request_id=4, mission_digest=digest, reason="sub_task_budget", steps=12, sub_tasks_done=1
        ),
    )
    gw.poll()
    again = bus.sent_on(keys.SHORE_PLAN_COMPACT)[-1]
    assert again.status == "ok" and again.request_id == 4 and len(again.sub_tasks) == 3
    # An operator's mission sent from shore is known here too.
    bus.publish(keys.SHORE_MISSION, Mission(mission_id=2, text="Go to the orange buoy."))
    bus.publish(
        keys.SHORE_PLAN_REQUEST_COMPACT,
        PlanRequestCompact(request_id=5, mission_digest=mission_digest("Go to the orange buoy.")),
    )
    gw.poll()
    buoy = bus.sent_on(keys.SHORE_PLAN_COMPACT)[-1]
    assert buoy.status == "ok" and buoy.sub_tasks[-1].target.kind == "buoy"


def test_a_plan_the_link_cannot_carry_in_time_is_refused_at_the_shore_and_counted() -> None:
    gw, bus = embedded(deadline_s=5.0)  # the compact case study needs ~11 s over fsk80
    bus.publish(keys.SHORE_LINK_STATE, link_state("acoustic_fsk80"))
    before = count(NOT_SENT, "too_large_for_link")
    bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=1, mission=CASE))
    gw.poll()
    (c,) = bus.sent_on(keys.SHORE_PLAN_COMPACT)
    assert c.status == "too_large" and c.sub_tasks == () and "acoustic_fsk80" in c.refusal
    assert len(encode(c)) <= 64 and count(NOT_SENT, "too_large_for_link") - before == 1
    assert bus.sent_on(keys.SHORE_PLAN_RECORD)  # what could not be sent is still on the shore's record


def test_a_prose_only_planner_cannot_go_compact_and_says_so() -> None:
    with ChatServer(lambda role, body: plan_json("turn left to the far pillar", "approach it")) as server:
        gw, bus = scripted(server.base_url)
        before = count(NOT_SENT, "no_compact_form")
        bus.publish(keys.SHORE_LINK_STATE, link_state("acoustic_psk_mid"))  # 1.3 kbit/s: the prose fits 30 s
        bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=1, mission=CASE))
        gw.poll()
        (p,) = bus.sent_on(keys.SHORE_PLAN)
        assert (
            p.ok
            and p.reasoning == ""
            and [s.instruction for s in p.sub_tasks][0] == "turn left to the far pillar"
        )
        assert count(NOT_SENT, "no_compact_form") - before == 1
        bus.publish(keys.SHORE_LINK_STATE, link_state("acoustic_m64"))  # 64 bit/s: not in 30 s
        bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=2, mission=CASE))
        gw.poll()
        (c,) = bus.sent_on(keys.SHORE_PLAN_COMPACT)
        assert c.status == "too_large" and count(NOT_SENT, "too_large_for_link") >= 1


FAR = TargetRef(kind="pillar", rank="farthest")
PLAN = Plan(
    stamp_ns=1,
    request_id=7,
    mission=CASE,
    reasoning="think " * 100,
    sub_tasks=(
        SubTask(instruction="find it", done_when="seen"),
        SubTask(instruction="go", done_when="there"),
    ),
)
SPECS = (
    SubTaskSpec(action="find", target=FAR, done="in_view"),
    SubTaskSpec(action="approach", target=FAR, done="close", distance_cm=80),
)


def test_choose_form() -> None:
    kw = dict(assume_wide=True, deadline_s=30.0)
    wide = logic.choose_form(PLAN, SPECS, link_state("tether"), **kw)  # type: ignore[arg-type]
    assert wide.form == "full" and wide.message == PLAN and wide.reason == "" and wide.delivery_s < 0.01
    narrow = logic.choose_form(PLAN, SPECS, link_state("acoustic_fsk80"), **kw)  # type: ignore[arg-type]
    assert (
        isinstance(narrow.message, PlanCompact)
        and narrow.message.sub_tasks == SPECS
        and narrow.reason == "narrow_link"
    )
    assert narrow.delivery_s == pytest.approx(
        load_profile("acoustic_fsk80").budget("down").delivery_s(narrow.size_b)
    )
    # No link state yet: as configured. A link that is down now (a window to come): queued, not refused.
    assert logic.choose_form(PLAN, SPECS, None, **kw).form == "full"  # type: ignore[arg-type]
    assert logic.choose_form(PLAN, SPECS, None, assume_wide=False, deadline_s=30.0).form == "compact"
    down = logic.choose_form(PLAN, None, link_state("none"), **kw)  # type: ignore[arg-type]
    assert down.form == "full" and down.message.reasoning == "" and not down.refused_for_link  # type: ignore[union-attr]
    # A refusal or a failure crosses as its status, in a few bytes.
    refused = Plan(request_id=7, mission=CASE, ok=False, refusal="I do not know 'shipwreck'.")
    r = logic.choose_form(refused, None, link_state("acoustic_m64"), **kw)  # type: ignore[arg-type]
    assert (
        isinstance(r.message, PlanCompact)
        and r.message.status == "refused"
        and r.message.refusal.startswith("I do")
    )
    failed = Plan(request_id=7, mission=CASE, ok=False, failed=True, refusal="cloud model unavailable")
    f = logic.choose_form(failed, None, link_state("acoustic_m64"), **kw)  # type: ignore[arg-type]
    assert isinstance(f.message, PlanCompact) and f.message.status == "failed" and f.size_b < 64
