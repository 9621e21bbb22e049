"""Brain gateway: plan sizing and caching (pure), and the service on a MemoryBus against a real HTTP server."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest

from services.brain_gateway import logic
from services.brain_gateway.logic import AnsweredCache, PlanLimits
from services.brain_gateway.service import PLANS, BrainGateway, BrainGatewayConfig
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import Plan, PlanRequest, SubTask
from shared.vlm.config import VlmConfig
from shared.wire import encode
from tests.cerebellum.chat_server import ChatServer, plan_json
from tests.support import free_port

REQ = PlanRequest(request_id=3, mission="go to the farthest pillar and avoid the middle one", snapshot=b"")


def big_plan(n: int = 20, text_len: int = 400) -> Plan:
    return Plan(
        request_id=1,
        mission="m",
        reasoning="because " * 500,
        sub_tasks=tuple(
            SubTask(instruction=f"{i} " + "x" * text_len, done_when="y" * text_len) for i in range(n)
        ),
    )


@pytest.mark.parametrize("max_bytes", [2048, 700, 300])
def test_fit_plan_fits_the_link_and_keeps_order(max_bytes: int) -> None:
    lim = PlanLimits(max_plan_bytes=max_bytes)
    out = logic.fit_plan(big_plan(), lim)
    assert len(encode(out)) <= max_bytes or len(out.sub_tasks) == 1
    assert 1 <= len(out.sub_tasks) <= lim.max_sub_tasks
    assert [s.instruction.split()[0] for s in out.sub_tasks] == [str(i) for i in range(len(out.sub_tasks))]
    assert all(len(s.instruction) <= lim.max_instruction_chars for s in out.sub_tasks)


def test_fit_plan_leaves_a_small_plan_alone() -> None:
    p = Plan(
        request_id=1,
        mission="m",
        reasoning="short",
        sub_tasks=(SubTask(instruction="go", done_when="there"),),
    )
    assert logic.fit_plan(p, PlanLimits()) == p


def test_plan_from_reply_and_refusal() -> None:
    ok = logic.plan_from_reply(
        REQ, reasoning="r", sub_tasks=(SubTask(instruction="a"),), refusal="", model="m", stamp_ns=5
    )
    assert ok.ok and ok.request_id == 3 and ok.mission == REQ.mission and ok.stamp_ns == 5
    no = logic.plan_from_reply(
        REQ, reasoning="r", sub_tasks=(), refusal="no target named", model="m", stamp_ns=5
    )
    assert not no.ok and no.refusal == "no target named" and no.sub_tasks == ()
    empty = logic.plan_from_reply(REQ, reasoning="r", sub_tasks=(), refusal="", model="m", stamp_ns=5)
    assert not empty.ok and empty.refusal


def test_answered_cache_is_bounded_and_keyed_on_mission() -> None:
    cache = AnsweredCache(2)
    p = Plan(request_id=1, mission="a")
    for i in range(3):
        cache.put(PlanRequest(request_id=i, mission="a"), p)
    assert len(cache) == 2 and cache.get(PlanRequest(request_id=0, mission="a")) is None
    assert cache.get(PlanRequest(request_id=2, mission="a")) is p
    assert cache.get(PlanRequest(request_id=2, mission="b")) is None


def _outcome(name: str, vehicle: str = "auv0") -> float:
    return PLANS.labels(vehicle, name)._value.get()


_made: list[BrainGateway] = []


@pytest.fixture(autouse=True)
def _close_gateways() -> Iterator[None]:
    yield
    while _made:
        _made.pop().close()


def make(url: str, **kw: object) -> tuple[BrainGateway, MemoryBus]:
    bus = MemoryBus()
    cfg = BrainGatewayConfig(
        vlm=VlmConfig(base_url=url, retries=0, timeout_s=5.0, connect_timeout_s=1.0), **kw
    )  # type: ignore[arg-type]
    gw = BrainGateway(cfg, bus, WallClock())
    _made.append(gw)
    return gw, bus


def test_answers_a_plan_request_and_repeats_from_cache() -> None:
    with ChatServer(lambda role, body: plan_json("turn left to the far pillar", "approach it")) as server:
        gw, bus = make(server.base_url)
        before = _outcome("repeat")
        bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
        assert gw.poll()
        assert not gw.poll()  # nothing more queued
        plans = bus.sent_on(keys.SHORE_PLAN)
        assert len(plans) == 1 and plans[0].ok and plans[0].request_id == 3 and plans[0].model == "scripted"
        assert [s.instruction for s in plans[0].sub_tasks] == ["turn left to the far pillar", "approach it"]
        assert plans[0].reasoning == "scripted plan"
        assert gw.last_plan_bytes == len(encode(plans[0])) <= 2048
        bus.publish(keys.SHORE_PLAN_REQUEST, REQ)  # the vehicle re-sent it
        gw.poll()
        again = bus.sent_on(keys.SHORE_PLAN)
        assert len(again) == 2 and again[1].sub_tasks == plans[0].sub_tasks
        assert server.count("plan") == 1 and _outcome("repeat") - before == 1
        sent = server.requests[0]
        assert "farthest pillar" in json.dumps(sent["messages"])


def test_refusal_is_passed_on() -> None:
    reply = json.dumps(
        {"reasoning": "no object named", "sub_tasks": [], "refusal": "I cannot tell what to find"}
    )
    with ChatServer(lambda role, body: reply) as server:
        gw, bus = make(server.base_url)
        bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
        gw.poll()
        p = bus.sent_on(keys.SHORE_PLAN)[0]
        assert not p.ok and p.refusal == "I cannot tell what to find" and p.sub_tasks == ()


def test_garbage_after_the_repair_retry_is_a_refusal() -> None:
    with ChatServer(lambda role, body: "Sure! Here is my plan: go there.") as server:
        gw, bus = make(server.base_url)
        before = _outcome("bad_reply_no_json")
        bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
        gw.poll()
        p = bus.sent_on(keys.SHORE_PLAN)[0]
        assert not p.ok and "no valid plan" in p.refusal
        assert server.count("plan") == 2 and _outcome("bad_reply_no_json") - before == 1


def test_dead_cloud_model_gets_an_answer_and_is_not_cached() -> None:
    gw, bus = make(f"http://127.0.0.1:{free_port()}/v1")
    bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
    bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
    gw.poll()
    gw.poll()
    plans = bus.sent_on(keys.SHORE_PLAN)
    assert len(plans) == 2 and all(
        not p.ok and p.failed and "unavailable: no connection to http" in p.refusal for p in plans
    )
    assert len(gw.cache_for("auv0")) == 0


def test_oversized_plan_is_trimmed_to_the_link() -> None:
    steps = [f"step {i}: " + "swim carefully " * 30 for i in range(30)]
    with ChatServer(lambda role, body: plan_json(*steps, reasoning="long " * 2000)) as server:
        gw, bus = make(server.base_url, limits=PlanLimits(max_plan_bytes=1024))
        bus.publish(keys.SHORE_PLAN_REQUEST, REQ)
        gw.poll()
        p = bus.sent_on(keys.SHORE_PLAN)[0]
        assert p.ok and len(encode(p)) <= 1024 and p.sub_tasks[0].instruction.startswith("step 0:")
