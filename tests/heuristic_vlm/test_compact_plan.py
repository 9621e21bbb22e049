"""The compact plan says what the full one says: for every library mission, the executor gets the same input.

The embedded cloud brain answers over its real HTTP API (WSGI transport), the gateway picks the
form by the link state it is given, the compact plan crosses as bytes, and the vehicle renders it
(shared/plan_text.py); the executor's prompt is then compared with the one the full plan gives.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import cv2
import httpx
import pytest

from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.camera.render import RenderParams, render_view
from services.heuristic_vlm.app import App
from services.link_emu.profiles import load_profile
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import LinkState, Plan, PlanCompact, PlanRequest
from shared.plan_text import mission_digest, plan_from_compact
from shared.scenario import builtin_scenarios, load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig
from shared.wire import decode, encode

LIBRARY = builtin_scenarios()
_ids = itertools.count(1)  # the gateway answers a repeated (request_id, mission) from its cache


def link_state(profile: str) -> LinkState:
    p = load_profile(profile)
    return LinkState(profile=p.name, wide=p.wide, up=p.budget("up"), down=p.budget("down"))


def first_view(scenario: str) -> bytes:
    sc = load_scenario(scenario)
    img = render_view(
        sc, sc.start.position_m, (0.0, 0.0, sc.start.yaw_rad), RenderParams(width=160, height=120)
    )
    return bytes(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 40])[1].tobytes())


@pytest.fixture(scope="module")
def gateway() -> Iterator[tuple[BrainGateway, MemoryBus]]:
    bus = MemoryBus()
    cfg = BrainGatewayConfig(vlm=VlmConfig(base_url="http://embedded.invalid/v1", retries=0))
    client = VlmClient(cfg.vlm, transport=httpx.WSGITransport(app=App()), env={})
    gw = BrainGateway(cfg, bus, WallClock(), planner=Planner(client))
    yield gw, bus
    client.close()


def ask(gw: BrainGateway, bus: MemoryBus, req: PlanRequest, profile: str) -> bytes:
    """The bytes the gateway puts on the downlink for `req` while the link is `profile`."""
    bus.publish(keys.SHORE_LINK_STATE, link_state(profile))
    bus.sent.clear()
    bus.publish(keys.SHORE_PLAN_REQUEST, req)
    assert gw.poll()
    down = [d for k, d in bus.sent if k in (bus.key(keys.SHORE_PLAN), bus.key(keys.SHORE_PLAN_COMPACT))]
    assert len(down) == 1
    return down[0]


@pytest.mark.parametrize("scenario", LIBRARY)
@pytest.mark.parametrize("snapshot", [False, True], ids=["no_snapshot", "snapshot"])
def test_the_executor_gets_the_same_input_from_the_full_and_the_compact_plan(
    gateway: tuple[BrainGateway, MemoryBus], scenario: str, snapshot: bool
) -> None:
    gw, bus = gateway
    mission = load_scenario(scenario).mission
    shot = first_view(scenario) if snapshot else b""
    full = decode(
        Plan, ask(gw, bus, PlanRequest(request_id=next(_ids), mission=mission, snapshot=shot), "surface_wifi")
    )
    record = bus.sent_on(keys.SHORE_PLAN_RECORD)[-1]  # the shore keeps the plan as made
    assert full.ok and full.reasoning and record.reasoning.startswith(full.reasoning.rstrip("…"))
    wire = ask(gw, bus, PlanRequest(request_id=next(_ids), mission=mission, snapshot=shot), "acoustic_fsk80")
    compact = decode(PlanCompact, wire)
    assert compact.status == "ok" and compact.mission_digest == mission_digest(mission)
    assert b"Approach" not in wire and len(wire) <= 128  # typed fields, no sentences, a few 32 B frames
    assert bus.sent_on(keys.SHORE_PLAN_RECORD)[-1].reasoning == record.reasoning  # the prose stayed on shore
    vehicle = plan_from_compact(compact, mission)
    assert vehicle.sub_tasks == full.sub_tasks
    executor = Executor(None)  # type: ignore[arg-type]  (only the prompt is built)
    for i in range(len(full.sub_tasks)):
        assert executor.user_prompt(
            mission, vehicle.sub_tasks[i], i, vehicle.sub_tasks, ["step 1: hold low"], "s"
        ) == executor.user_prompt(mission, full.sub_tasks[i], i, full.sub_tasks, ["step 1: hold low"], "s")


def test_the_case_study_plan_fits_two_fsk80_frames(gateway: tuple[BrainGateway, MemoryBus]) -> None:
    gw, bus = gateway
    mission = load_scenario("case_study").mission
    full = ask(
        gw,
        bus,
        PlanRequest(request_id=next(_ids), mission=mission, snapshot=first_view("case_study")),
        "tether",
    )
    wire = ask(
        gw,
        bus,
        PlanRequest(request_id=next(_ids), mission=mission, snapshot=first_view("case_study")),
        "acoustic_fsk80",
    )
    fsk = load_profile("acoustic_fsk80")
    assert len(fsk.fragments("down", len(wire))) <= 2 < len(fsk.fragments("down", len(full)))
    assert len(encode(decode(PlanCompact, wire))) == len(wire)
