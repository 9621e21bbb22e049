"""One gateway, several vehicles: the fair queue (pure) and the service on a MemoryBus against a real
HTTP model server. Each vehicle gets its own plans only, in turn; a flood or a slow vehicle does
not starve another; the bounds turn requests away with an answer and a count; the lockstep
hand-over goes to the vehicle that asked."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from services.brain_gateway import fair
from services.brain_gateway.fair import FairQueue
from services.brain_gateway.service import REJECTED, BrainGateway, BrainGatewayConfig
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import ClockHold, Plan, PlanRequest
from shared.vlm.config import VlmConfig
from shared.wire import decode
from tests.cerebellum.chat_server import ChatServer, plan_json

DEADLINE_S = 20.0


# -- the queue alone


def test_round_robin_serves_each_vehicle_in_turn_whatever_it_queued() -> None:
    q: FairQueue[str] = FairQueue(max_per_vehicle=10, max_total=30)
    for i in range(5):
        q.offer("a", f"a{i}")
    q.offer("b", "b0")
    q.offer("c", "c0")
    q.offer("c", "c1")
    order = []
    while (job := q.take()) is not None:
        order.append(job[1])
        q.done(job[0])
    assert order == ["a0", "b0", "c0", "a1", "c1", "a2", "a3", "a4"]
    assert len(q) == 0 and q.vehicles() == []


def test_one_request_in_flight_per_vehicle() -> None:
    q: FairQueue[str] = FairQueue(max_per_vehicle=4, max_total=8)
    q.offer("a", "a0")
    q.offer("a", "a1")
    q.offer("b", "b0")
    assert q.take() == ("a", "a0")
    assert q.take() == ("b", "b0")
    assert q.take() is None  # a1 waits for a0's answer, however many workers ask
    q.done("a")
    assert q.take() == ("a", "a1")


def test_bounds_turn_away_and_a_flood_cannot_lock_others_out() -> None:
    q: FairQueue[str] = FairQueue(max_per_vehicle=3, max_total=4)
    turned = [t for i in range(5) for t in q.offer("a", f"a{i}")]
    assert [(t.item, t.reason) for t in turned] == [
        ("a3", fair.VEHICLE_QUEUE_FULL),
        ("a4", fair.VEHICLE_QUEUE_FULL),
    ]
    assert q.offer("b", "b0") == []  # total 4 now: full
    out = q.offer("c", "c0")  # c has none waiting, a has the most: a's newest makes room
    assert [(t.vehicle, t.item, t.reason) for t in out] == [("a", "a2", fair.PUSHED_OUT)]
    assert [t.item for t in q.offer("c", "c1")] == ["a1"]  # a: 2, b: 1, c: 1 -> a's newest again
    assert [(t.item, t.reason) for t in q.offer("c", "c2")] == [("c2", fair.QUEUE_FULL)]  # c has the most now
    assert [(t.item, t.reason) for t in q.offer("a", "a9")] == [("c1", fair.PUSHED_OUT)]
    assert [q.depth(v) for v in "abc"] == [2, 1, 1] and len(q) == 4


def test_vehicles_beyond_the_bound_are_turned_away_until_one_leaves() -> None:
    q: FairQueue[str] = FairQueue(max_per_vehicle=2, max_total=10, max_vehicles=2)
    q.offer("a", "a0")
    q.offer("b", "b0")
    assert q.offer("c", "c0")[0].reason == fair.TOO_MANY_VEHICLES
    v, _ = q.take() or ("", "")
    q.done(v)  # a's queue is empty and nothing in flight: it leaves the round
    assert q.offer("c", "c0") == []


# -- the service


def mission_of(body: dict[str, Any]) -> str:
    text = json.dumps(body["messages"])
    m = re.search(r"mission of (auv\d+) number (\d+)", text)
    assert m, text[:500]
    return f"{m.group(1)}#{m.group(2)}"


class Fleet:
    """A gateway on a MemoryBus and what each vehicle got back (decoded from its own shore keys)."""

    def __init__(self, url: str, **kw: Any) -> None:
        self.bus = MemoryBus(vehicle_id="shore")
        cfg = BrainGatewayConfig(
            vlm=VlmConfig(base_url=url, retries=0, timeout_s=30.0, connect_timeout_s=1.0), **kw
        )
        self.gw = BrainGateway(cfg, self.bus, WallClock())
        self.plans: dict[str, list[Plan]] = {}
        self.holds: dict[str, list[ClockHold]] = {}
        # The MemoryBus delivers on the publisher's thread: these see every message as it is sent.
        self._plan_in = self.bus.subscribe_raw(keys.any_vehicle_key(keys.SHORE_PLAN))
        self._hold_in = self.bus.subscribe_raw(keys.any_vehicle_key(keys.SIM_HOLD))
        self._lock = threading.Lock()

    def _collect(self) -> None:
        with self._lock:
            for inbox, topic, out in (
                (self._plan_in, keys.SHORE_PLAN, self.plans),
                (self._hold_in, keys.SIM_HOLD, self.holds),
            ):
                while (item := inbox.take()) is not None:
                    v = keys.vehicle_of(topic, item[0])
                    assert v is not None, item[0]
                    out.setdefault(v, []).append(decode(topic.msg, item[1]))  # type: ignore[arg-type]

    def ask(self, vehicle: str, request_id: int, n: int | None = None) -> None:
        text = f"go to the pillar: the mission of {vehicle} number {request_id if n is None else n}"
        req = PlanRequest(request_id=request_id, mission=text)
        self.bus.publisher(keys.SHORE_PLAN_REQUEST, vehicle=vehicle).put(req)

    def got(self, vehicle: str) -> list[Plan]:
        self._collect()
        return list(self.plans.get(vehicle, []))

    def held(self, vehicle: str) -> list[ClockHold]:
        self._collect()
        return list(self.holds.get(vehicle, []))

    def wait(self, cond: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + DEADLINE_S
        while not cond():
            assert time.monotonic() < deadline, what
            time.sleep(0.01)


@pytest.fixture
def echo_server() -> Iterator[ChatServer]:
    """Plans that say which vehicle's mission they answer (taken from the prompt the model got)."""
    with ChatServer(lambda role, body: plan_json(f"reach it for {mission_of(body)}")) as server:
        yield server


def test_each_vehicle_gets_its_own_plans_and_no_other(echo_server: ChatServer) -> None:
    f = Fleet(echo_server.base_url)
    try:
        for rid in (1, 2):
            for v in ("auv0", "auv1", "auv2"):
                f.ask(v, rid)
        while f.gw.poll():
            pass
        for v in ("auv0", "auv1", "auv2"):
            plans = f.got(v)
            assert [p.request_id for p in plans] == [1, 2]
            assert [p.sub_tasks[0].instruction for p in plans] == [
                f"reach it for {v}#1",
                f"reach it for {v}#2",
            ]
            assert all(f"mission of {v} " in p.mission for p in plans)
        # The same request id and mission text from two vehicles: two model calls, two answers, no
        # plan repeated across vehicles from a cache.
        calls = echo_server.count("plan")
        f.ask("auv0", 7, n=70)
        f.ask("auv1", 7, n=70)
        while f.gw.poll():
            pass
        assert echo_server.count("plan") == calls + 2
        assert f.got("auv0")[-1].sub_tasks[0].instruction == "reach it for auv0#70"
        assert f.got("auv1")[-1].sub_tasks[0].instruction == "reach it for auv1#70"
        f.ask("auv1", 7, n=70)  # re-sent over a lossy link: from auv1's cache, no model call
        assert f.gw.poll() and echo_server.count("plan") == calls + 2
        assert f.got("auv1")[-1].sub_tasks == f.got("auv1")[-2].sub_tasks
    finally:
        f.gw.close()


def test_a_flood_from_one_vehicle_does_not_delay_another_beyond_its_turn(echo_server: ChatServer) -> None:
    f = Fleet(echo_server.base_url, max_queued_per_vehicle=16)
    try:
        for rid in range(12):
            f.ask("auv0", rid)
        f.ask("auv1", 100)
        answered: list[str] = []
        while f.gw.poll():
            answered = [v for v in ("auv0", "auv1") for _ in f.got(v)]
            if f.got("auv1"):
                break
        assert len(f.got("auv1")) == 1 and len(f.got("auv0")) == 1, answered  # auv1 went second
    finally:
        f.gw.close()


def test_a_slow_vehicle_holds_one_worker_and_the_others_go_on() -> None:
    release = threading.Event()

    def answer(role: str, body: dict[str, Any]) -> str:
        who = mission_of(body)
        if who.startswith("auv0"):
            release.wait(DEADLINE_S)  # auv0's model call hangs until the others were served
        return plan_json(f"reach it for {who}")

    with ChatServer(answer) as server:
        f = Fleet(server.base_url, workers=2)
        stop = threading.Event()
        runner = threading.Thread(target=f.gw.run, args=(stop,), daemon=True)
        runner.start()
        try:
            f.ask("auv0", 1)
            f.ask("auv0", 2)
            f.wait(lambda: server.count("plan") == 1, "auv0's first call did not start")
            for rid in range(3):
                f.ask("auv1", rid)
                f.ask("auv2", rid)
            f.wait(
                lambda: len(f.got("auv1")) == 3 and len(f.got("auv2")) == 3, "the other vehicles were starved"
            )
            assert f.got("auv0") == [] and server.count("plan") == 7  # auv0's second waits for its first
            release.set()
            f.wait(lambda: [p.request_id for p in f.got("auv0")] == [1, 2], "auv0's plans, in order")
        finally:
            release.set()
            stop.set()
            runner.join(10)
            f.gw.close()


def test_requests_beyond_the_bounds_are_answered_busy_and_counted(echo_server: ChatServer) -> None:
    f = Fleet(echo_server.base_url, max_queued_per_vehicle=2, max_queued=3)
    before = REJECTED.labels("auv0", fair.VEHICLE_QUEUE_FULL)._value.get()
    try:
        for rid in range(5):
            f.ask("auv0", rid)  # 0 and 1 queue; 2, 3, 4 are turned away at once
        f.ask("auv1", 50)  # the total (3) is now full
        f.ask("auv2", 60)  # fewer waiting than auv0: auv0's newest makes room
        while f.gw.poll():
            pass
        got = {v: [(p.request_id, p.ok) for p in f.got(v)] for v in ("auv0", "auv1", "auv2")}
        busy = [p for p in f.got("auv0") if p.failed]
        assert sorted(p.request_id for p in busy) == [1, 2, 3, 4], got
        assert all("busy" in p.refusal for p in busy)
        assert [rid for rid, ok in got["auv0"] if ok] == [0]
        assert got["auv1"] == [(50, True)] and got["auv2"] == [(60, True)]
        assert REJECTED.labels("auv0", fair.VEHICLE_QUEUE_FULL)._value.get() - before == 3
        assert REJECTED.labels("auv0", fair.PUSHED_OUT)._value.get() >= 1
        assert f.gw.rejected == 4 and echo_server.count("plan") == 3
    finally:
        f.gw.close()


def test_the_lockstep_hand_over_goes_to_the_vehicle_that_asked(echo_server: ChatServer) -> None:
    f = Fleet(
        echo_server.base_url,
        participant="brain_gateway",
        link_participant="link_emu",
        max_queued_per_vehicle=1,
    )
    try:
        f.ask("auv1", 1)
        f.ask("auv2", 1)
        f.ask("auv2", 2)  # turned away: its hand-over is released too, or auv2's clock would wait
        while f.gw.poll():
            pass
        for v, n in (("auv1", 1), ("auv2", 2)):
            holds = [(h.participant, h.hold) for h in f.held(v)]
            assert holds == [("link_emu", True), ("brain_gateway", False)] * n, (v, holds)
        assert f.held("auv0") == [] and f.held("shore") == []
    finally:
        f.gw.close()


def test_an_undecodable_request_or_key_is_counted_and_the_queue_goes_on(echo_server: ChatServer) -> None:
    f = Fleet(echo_server.base_url)
    try:
        f.bus.publish_raw(keys.SHORE_PLAN_REQUEST.key("auv3"), b"\xc1 not msgpack")
        f.ask("auv3", 1)
        while f.gw.poll():
            pass
        assert [p.request_id for p in f.got("auv3")] == [1]
        assert f.bus.rejected == 1
    finally:
        f.gw.close()
