"""The cerebellum's step cycle on a MemoryBus, against a real HTTP chat-completions server.

The test plays the simulator and the MPC: it acknowledges each ClockHold with SimClock(paused),
answers each MotionCmd with MotionStatus(done), and moves the sim clock by hand.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest

from services.cerebellum.service import FALLBACKS, Cerebellum, CerebellumConfig, Phase
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock
from shared.config import ConfigError
from shared.messages import (
    CameraFrame,
    ClockHold,
    EnhancedFrame,
    Mission,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    SubTask,
)
from shared.messages import SimClock as SimClockMsg
from shared.vlm.config import VlmConfig
from tests.cerebellum.chat_server import ChatServer, decision_json
from tests.support import REPO, free_port

MISSION = Mission(mission_id=7, text="go to the farthest pillar and avoid the middle one")
STEP_NS = 20_000_000


def jpeg(w: int = 64, h: int = 48) -> bytes:
    img = np.full((h, w, 3), 40, np.uint8)
    cv2.circle(img, (w // 2, h // 2), 6, (0, 220, 255), -1)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return bytes(buf.tobytes())


class Peer:
    """The simulator and the MPC, as far as the cerebellum can tell."""

    def __init__(self, bus: MemoryBus, clock: SimClock, ack: bool = True, answer_motion: bool = True) -> None:
        self.bus, self.clock, self.seq = bus, clock, 0
        self.holds: list[ClockHold] = []
        self.cmds: list[MotionCmd] = []
        self.ack, self.answer_motion = ack, answer_motion
        bus.on_message(keys.SIM_HOLD, self._on_hold)
        bus.on_message(keys.MOTION_CMD, self._on_cmd)

    def _on_hold(self, h: ClockHold) -> None:
        self.holds.append(h)
        if h.hold and self.ack:
            self.bus.publish(keys.SIM_CLOCK, SimClockMsg(stamp_ns=self.clock.now_ns(), step=self.seq, mode="lockstep", paused=True))

    def _on_cmd(self, c: MotionCmd) -> None:
        self.cmds.append(c)
        if self.answer_motion:
            self.bus.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=c.cmd_id, phase="idle", done=True))

    def state(self, frame_state_seq: int | None = None, data: bytes | None = None) -> None:
        """One sim step: a NavState (and optionally a frame rendered at some state seq)."""
        self.seq += 1
        self.clock.advance(STEP_NS)
        self.bus.publish(keys.NAV_STATE, NavState(
            stamp_ns=self.clock.now_ns(), seq=self.seq, position_ned_m=(0.1 * self.seq, 0.0, 1.5),
            euler_rad=(0.0, 0.0, 0.0), velocity_body_mps=(0.0, 0.0, 0.0), angular_velocity_body_radps=(0.0, 0.0, 0.0),
            depth_m=1.5,
        ))  # fmt: skip
        if frame_state_seq is not None:
            self.bus.publish(keys.CAMERA_ENHANCED, EnhancedFrame(
                stamp_ns=self.clock.now_ns(), seq=self.seq, state_seq=frame_state_seq, width=64, height=48,
                data=jpeg() if data is None else data,
            ))  # fmt: skip


_made: list[Cerebellum] = []


@pytest.fixture(autouse=True)
def _close_cerebellums() -> Iterator[None]:
    yield
    while _made:
        _made.pop().close()  # closes the model client's connections (unclosed sockets fail the run)


def make(server_url: str, **overrides: Any) -> tuple[Cerebellum, MemoryBus, SimClock, Peer]:
    bus, clock = MemoryBus(), SimClock(start_ns=1_000_000_000)
    peer = Peer(bus, clock, ack=overrides.pop("ack", True), answer_motion=overrides.pop("answer_motion", True))
    fields: dict[str, Any] = dict(think_latency_s=0.5, frame_wait_s=0.05, pause_ack_timeout_s=0.1, snapshot_wait_s=0.0)
    cfg = CerebellumConfig(
        vlm=VlmConfig(base_url=server_url, retries=0, timeout_s=5.0, connect_timeout_s=1.0, backoff_s=0.0),
        **{**fields, **overrides},
    )
    c = Cerebellum(cfg, bus, clock)
    _made.append(c)
    return c, bus, clock, peer


def drive(c: Cerebellum, peer: Peer, until: Phase, max_polls: int = 400, frame_every: int = 5) -> None:
    """Poll, stepping the sim (one state a poll, a frame every `frame_every` steps) until a phase is reached."""
    for _ in range(max_polls):
        if c.poll() is until:
            return
        if not c.holding_clock:  # in lockstep the sim does not advance while held
            peer.state(peer.seq + 1 if (peer.seq + 1) % frame_every == 0 else None)
    raise AssertionError(f"phase {until} not reached; at {c.phase}")


def scripted(*decisions: str) -> Iterator[str]:
    return itertools.chain(decisions, itertools.repeat(decisions[-1]))


def test_dbm_cycle_plan_steps_closure() -> None:
    script = scripted(
        decision_json("left", "medium", reasoning="far pillar on the left"),
        decision_json("hold", sub_task_done=True, reasoning="facing it"),
        decision_json("forward", "high", mission_done=True, reasoning="at the pillar"),
    )
    with ChatServer(lambda role, body: next(script)) as server:
        c, bus, clock, peer = make(server.base_url)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.PLAN_WAIT
        reqs = bus.sent_on(keys.UPLINK_PLAN_REQUEST)
        assert len(reqs) == 1 and reqs[0].mission == MISSION.text and reqs[0].reason == "start"
        assert (reqs[0].snapshot_width, reqs[0].snapshot_height) == (160, 120) and 0 < len(reqs[0].snapshot) < 10_000
        assert peer.cmds[-1].direction == "hold"  # holds station while the plan is on its way
        assert c.poll() is Phase.PLAN_WAIT  # no plan yet: keeps waiting
        bus.publish(keys.DOWNLINK_PLAN, Plan(
            request_id=reqs[0].request_id, mission=MISSION.text, model="cloud",
            sub_tasks=(SubTask(instruction="turn to the far pillar", done_when="it is centred"),
                       SubTask(instruction="go to it", done_when="it fills the view")),
        ))  # fmt: skip
        assert c.poll() is Phase.LATENCY  # plan taken, clock held, model asked, clock released
        # Releases are always sent (the clock may be held on our behalf); one hold, then its release.
        holds = [h.hold for h in peer.holds]
        assert holds.count(True) == 1 and holds[holds.index(True) + 1] is False
        assert bus.sent_on(keys.DECISION) == []  # think latency not charged yet
        clock.advance(400_000_000)
        assert c.poll() is Phase.LATENCY
        clock.advance(100_000_000)
        drive(c, peer, Phase.DONE)
        decisions = bus.sent_on(keys.DECISION)
        assert [d.decision for d in decisions] == ["left", "hold", "forward"]
        assert [d.sub_task_index for d in decisions] == [0, 0, 1]
        assert decisions[0].sub_task == "turn to the far pillar" and decisions[2].mission_done
        assert all(d.model == "scripted" and d.latency_ms > 0 and not d.fallback for d in decisions)
        assert all(d.frame_seq >= 0 and d.mode == "dbm" for d in decisions)
        moves = [m for m in peer.cmds if m.cmd_id in {d.cmd_id for d in decisions}]
        assert [(m.direction, m.velocity) for m in moves] == [("left", "medium"), ("hold", "low"), ("hold", "low")]
        assert peer.cmds[-1].direction == "hold"  # the final stop
        assert c.current is not None and c.current.status == "success"
        assert not c.holding_clock and peer.holds[-1].hold is False
        # the executor saw the sub-task and the state in its prompt
        user = server.requests[0]["messages"][1]["content"]
        text = user[0]["text"] if isinstance(user, list) else user
        assert "turn to the far pillar" in text and "depth 1.50 m" in text
        assert isinstance(user, list) and user[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")


def test_frame_is_the_newest_rendered_at_or_before_the_paused_step() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm")
        peer.state(1)
        c.poll()  # no mission yet: frames are kept
        bus.publish(keys.MISSION, MISSION)
        peer.seq = 3  # the sim will report paused at step 4 after the next state
        peer.state(None)
        bus.publish(keys.CAMERA_ENHANCED, EnhancedFrame(seq=50, state_seq=9, width=64, height=48, data=jpeg()))
        assert c.poll() is Phase.LATENCY
        clock.advance(500_000_000)
        c.poll()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.frame_seq == 1 and d.mode == "sbm" and d.sub_task_index == -1  # seq 9 is from the future
        assert bus.sent_on(keys.UPLINK_PLAN_REQUEST) == []


def test_plan_timeout_falls_back_to_the_mission_as_one_sub_task() -> None:
    with ChatServer(lambda role, body: decision_json("right")) as server:
        c, bus, clock, peer = make(server.base_url, plan_timeout_s=10.0, plan_retry_s=2.0, plan_retry_max_s=4.0)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        for _ in range(9):
            assert c.poll() is Phase.PLAN_WAIT
            clock.advance(1_000_000_000)
        # requests at 0 s, 2 s, 6 s (backoff 2, 4, 4 ...): re-sent while the link is down
        assert [r.reason for r in bus.sent_on(keys.UPLINK_PLAN_REQUEST)] == ["start", "retry", "retry"]
        holds = [m for m in peer.cmds if m.direction == "hold"]
        assert len(holds) >= 8  # station keeping refreshed every hold_refresh_s
        clock.advance(1_000_000_000)
        assert c.poll() is Phase.LATENCY
        assert c.current is not None and c.current.plan_source == "fallback"
        clock.advance(500_000_000)
        c.poll()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.sub_task == MISSION.text and d.decision == "right" and not d.fallback
        # the link came back: a late answer to one of the requests still replaces the fallback
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=2, mission=MISSION.text, sub_tasks=(SubTask(instruction="a"),)))
        c.poll()
        assert c.current.plan_source == "cloud" and c.current.plan[0].instruction == "a"


def test_exhausted_plan_asks_for_a_new_one_and_holds_meanwhile() -> None:
    script = scripted(decision_json("forward", sub_task_done=True), decision_json("left"))
    with ChatServer(lambda role, body: next(script)) as server:
        c, bus, clock, peer = make(server.base_url)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        c.poll()
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="a"),)))
        drive(c, peer, Phase.PLAN_WAIT)
        assert c.poll() is Phase.PLAN_WAIT
        reqs = bus.sent_on(keys.UPLINK_PLAN_REQUEST)
        assert [r.reason for r in reqs] == ["start", "plan_exhausted"] and "done: a" in reqs[1].progress
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="a"),)))
        assert c.poll() is Phase.PLAN_WAIT  # the re-sent first answer is not the new plan
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=2, mission=MISSION.text, sub_tasks=(SubTask(instruction="b"),)))
        drive(c, peer, Phase.READY)  # the command went out and the (test) MPC reported it done
        d = bus.sent_on(keys.DECISION)[-1]
        assert d.sub_task == "b" and d.decision == "left"


def test_refused_plan_falls_back_at_once_and_late_plans_are_ignored() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        c.poll()
        rid = bus.sent_on(keys.UPLINK_PLAN_REQUEST)[0].request_id
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=rid, mission=MISSION.text, ok=False, refusal="cannot parse"))
        assert c.poll() is Phase.LATENCY and c.current is not None and c.current.plan_source == "fallback"
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=rid + 5, mission=MISSION.text, sub_tasks=(SubTask(instruction="x"),)))
        c.poll()
        assert c.current.plan_source == "fallback"


def _fallback_count(reason: str) -> float:
    return FALLBACKS.labels(reason)._value.get()


@pytest.mark.parametrize("garbage", ["I think we should go forward.", '{"decision": "sideways"}'])
def test_garbage_model_replies_become_counted_hold_fallbacks(garbage: str) -> None:
    with ChatServer(lambda role, body: garbage) as server:
        c, bus, clock, peer = make(server.base_url, max_consecutive_fallbacks=3)
        reason = "bad_reply_no_json" if garbage.startswith("I") else "bad_reply_schema"
        before = _fallback_count(reason)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        c.poll()
        bus.publish(keys.DOWNLINK_PLAN, Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="go"),)))
        for _ in range(3):
            assert c.poll() is Phase.LATENCY
            clock.advance(500_000_000)
            c.poll()
        assert c.phase is Phase.DONE
        ds = bus.sent_on(keys.DECISION)
        assert [d.fallback for d in ds] == [True] * 3 and all(d.decision == "hold" for d in ds)
        assert ds[0].fallback_reason == reason
        assert server.count("decision") == 6  # each step: the call and its one repair retry
        assert _fallback_count(reason) - before == 3
        assert c.current is not None and c.current.status == "failure" and "consecutive" in c.current.end_reason
        assert {m.direction for m in peer.cmds} == {"hold"}


def test_dead_model_server_holds_and_never_crashes() -> None:
    c, bus, clock, peer = make(f"http://127.0.0.1:{free_port()}/v1", mode="sbm", max_consecutive_fallbacks=2)
    peer.state(0)
    bus.publish(keys.MISSION, MISSION)
    assert c.poll() is Phase.LATENCY
    clock.advance(500_000_000)
    c.poll()
    d = bus.sent_on(keys.DECISION)[0]
    assert d.fallback and d.fallback_reason == "model_connect" and d.decision == "hold"


def test_bad_and_missing_frames() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm")
        bus.publish(keys.MISSION, MISSION)
        peer.state(1, data=b"\xff\xd8 not a jpeg")  # rejected and counted, never used
        assert c.poll() is Phase.FRAME_WAIT  # nothing usable: waits frame_wait_s (wall) ...
        assert bus.rejected == 1
        for _ in range(200):
            if c.poll() is Phase.LATENCY:
                break
            time.sleep(0.005)
        clock.advance(500_000_000)
        c.poll()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.fallback and d.fallback_reason == "no_frame" and d.decision == "hold"  # ... then holds
        assert server.count("decision") == 0


def test_a_late_pause_ack_sets_the_paused_step() -> None:
    with ChatServer(lambda role, body: decision_json("left")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", ack=False, pause_ack_timeout_s=30.0)
        for k in range(12):
            peer.state(k if k % 5 == 0 else None)
            c.poll()  # frames are latest-only on the bus: the cerebellum keeps its own short history
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.PAUSING and peer.holds[-1].hold
        assert c.poll() is Phase.PAUSING
        bus.publish(keys.SIM_CLOCK, SimClockMsg(step=7, mode="lockstep", paused=True))
        assert c.poll() is Phase.LATENCY and c.paused_step == 7
        clock.advance(500_000_000)
        c.poll()
        assert bus.sent_on(keys.DECISION)[0].frame_seq == 6  # the frame rendered at state 5 (seq 6 here)


def test_missing_pause_ack_is_counted_and_the_step_goes_on() -> None:
    with ChatServer(lambda role, body: decision_json("left")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", ack=False)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.PAUSING
        for _ in range(400):
            if c.poll() is Phase.LATENCY:
                break
            time.sleep(0.005)
        assert c.phase is Phase.LATENCY and not c.holding_clock


def test_motion_timeout_and_max_steps() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", answer_motion=False, max_steps=2, motion_timeout_s=2.0)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        for _ in range(2):
            c.poll()
            clock.advance(500_000_000)
            assert c.poll() is Phase.EXECUTING
            clock.advance(1_000_000_000)
            assert c.poll() is Phase.EXECUTING  # no status yet
            clock.advance(1_000_000_000)
            assert c.poll() is Phase.READY  # given up on, counted
        assert c.poll() is Phase.DONE and c.current is not None and "step budget" in c.current.end_reason
        assert len(bus.sent_on(keys.DECISION)) == 2


def test_new_mission_replaces_the_running_one_and_telemetry_goes_up() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", telemetry_period_s=1.0)
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        c.poll()
        bus.publish(keys.DOWNLINK_MISSION, dataclasses.replace(MISSION, mission_id=8, text="find the red buoy"))
        c.poll()
        assert c.current is not None and c.current.mission.text == "find the red buoy"
        tel = bus.sent_on(keys.UPLINK_TELEMETRY)
        assert tel and tel[0].position_ned_m[0] == pytest.approx(0.1)


@pytest.mark.parametrize(
    "field, value",
    [("plan_timeout_s", 0.0), ("max_steps", 0), ("snapshot_quality", 0), ("think_latency_s", -1.0), ("frames_kept", 0)],
)
def test_invalid_config_is_a_clear_error(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field.split("_")[0]):
        CerebellumConfig(**{field: value})  # type: ignore[arg-type]


def test_bad_config_exits_2() -> None:
    for module in ("services.cerebellum", "services.brain_gateway"):
        r = subprocess.run([sys.executable, "-m", module, "--set", "vlm.base_url=ftp://x"], capture_output=True,
                           timeout=60, cwd=REPO)  # fmt: skip
        assert r.returncode == 2 and b"vlm.base_url" in r.stderr


def test_realtime_mode_never_holds_the_clock_and_raw_frames_work() -> None:
    with ChatServer(lambda role, body: decision_json("backward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", lockstep=False, frame_topic="raw")
        peer.state(None)
        bus.publish(keys.CAMERA_RAW, CameraFrame(seq=4, state_seq=1, width=8, height=6, encoding="bgr8", data=bytes(144)))
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.LATENCY
        clock.advance(500_000_000)
        c.poll()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.decision == "backward" and d.frame_seq == 4 and not d.fallback
        assert peer.holds == [] and bus.sent_on(keys.SIM_HOLD) == []
        sent = server.requests[0]["messages"][1]["content"][1]["image_url"]["url"]
        assert sent.startswith("data:image/jpeg;base64,")  # raw bgr8 was encoded for the model


def test_a_corrupt_newest_frame_is_skipped_for_the_last_good_one() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm")
        peer.state(1)  # a good frame (seq 1)
        c.poll()
        peer.state(2, data=jpeg()[:200])  # a JPEG header that passes the arrival check, a body cut short
        c.poll()
        peer.state(None, data=None)
        bus.publish(keys.CAMERA_ENHANCED, EnhancedFrame(seq=9, state_seq=3, width=64, height=48, data=b"PNG?"))
        before = bus.rejected
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.LATENCY
        assert bus.rejected - before == 2  # the non-JPEG on arrival, the corrupt one when picked
        clock.advance(500_000_000)
        c.poll()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.frame_seq == 1 and not d.fallback
