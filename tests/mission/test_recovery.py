"""The runner's recovery on process events: a thinker's clock hold is let go when it dies and again
when it is back (`uvla faults` kill_brain_gateway stalled on a delivery hold placed while it was down)."""

from __future__ import annotations

import io

from services.mission.runner import MissionOptions, Progress, _recovery
from shared import keys
from shared.bus import MemoryBus
from shared.messages import ClockHold, Mission
from shared.scenario import load_scenario


def test_a_restarted_thinker_gets_its_hold_released_when_it_is_back() -> None:
    bus = MemoryBus()
    holds: list[ClockHold] = []
    missions: list[Mission] = []
    bus.on_message(keys.SIM_HOLD, holds.append)
    bus.on_message(keys.MISSION, missions.append)
    on_event = _recovery(
        bus, MissionOptions(text="Go to the pillar."), Progress(io.StringIO(), load_scenario("case_study"))
    )
    on_event("exit", "brain_gateway")
    on_event("restart", "brain_gateway")
    assert [(h.participant, h.hold) for h in holds] == [("brain_gateway", False)]
    on_event("up", "brain_gateway")
    assert [(h.participant, h.hold, h.reason) for h in holds][-1] == (
        "brain_gateway",
        False,
        "brain_gateway is back",
    )
    on_event("up", "brain_gateway")  # liveliness alone (a router blip): nothing more
    assert len(holds) == 2 and missions == []
    on_event("up", "camera")  # not restarted, not a thinker
    assert len(holds) == 2
