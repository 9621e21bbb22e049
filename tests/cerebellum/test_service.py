"""The cerebellum service (the I/O around the step machine) on a MemoryBus, against a real HTTP
chat-completions server: what goes on the bus, what the model is sent, metrics, the state file.

The test plays the simulator and the MPC: it acknowledges each ClockHold with SimClock(paused),
answers each MotionCmd with MotionStatus(done), and moves the sim clock by hand. The cycle's
rules themselves are tested without a bus in test_cycle.py.
"""

from __future__ import annotations

import dataclasses
import itertools
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest

from services.cerebellum.service import FALLBACKS, STATE_EVENTS, Cerebellum, CerebellumConfig, Phase, Rules
from services.cerebellum.state import state_path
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
            self.bus.publish(
                keys.SIM_CLOCK,
                SimClockMsg(stamp_ns=self.clock.now_ns(), step=self.seq, mode="lockstep", paused=True),
            )

    def _on_cmd(self, c: MotionCmd) -> None:
        self.cmds.append(c)
        if self.answer_motion:
            self.bus.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=c.cmd_id, phase="idle", done=True))

    def state(self, frame_state_seq: int | None = None, data: bytes | None = None) -> None:
        """One sim step: a NavState (and optionally a frame rendered at some state seq)."""
        self.seq += 1
        self.clock.advance(STEP_NS)
        self.bus.publish(
            keys.NAV_STATE,
            NavState(
                stamp_ns=self.clock.now_ns(),
                seq=self.seq,
                position_ned_m=(0.1 * self.seq, 0.0, 1.5),
                euler_rad=(0.0, 0.0, 0.0),
                velocity_body_mps=(0.0, 0.0, 0.0),
                angular_velocity_body_radps=(0.0, 0.0, 0.0),
                depth_m=1.5,
            ),
        )
        if frame_state_seq is not None:
            self.bus.publish(
                keys.CAMERA_ENHANCED,
                EnhancedFrame(
                    stamp_ns=self.clock.now_ns(),
                    seq=self.seq,
                    state_seq=frame_state_seq,
                    width=64,
                    height=48,
                    data=jpeg() if data is None else data,
                ),
            )


_made: list[Cerebellum] = []


@pytest.fixture(autouse=True)
def _close_cerebellums() -> Iterator[None]:
    yield
    while _made:
        _made.pop().close()  # closes the model client's connections (unclosed sockets fail the run)


def make(server_url: str, **overrides: Any) -> tuple[Cerebellum, MemoryBus, SimClock, Peer]:
    bus, clock = MemoryBus(), SimClock(start_ns=1_000_000_000)
    peer = Peer(
        bus, clock, ack=overrides.pop("ack", True), answer_motion=overrides.pop("answer_motion", True)
    )
    fields: dict[str, Any] = dict(
        think_latency_s=0.5, frame_wait_s=0.05, pause_ack_timeout_s=0.1, snapshot_wait_s=0.0
    )
    if "mode" in overrides or "max_consecutive_fallbacks" in overrides:
        overrides["rules"] = Rules(
            mode=overrides.pop("mode", "dbm"),
            max_consecutive_fallbacks=overrides.pop("max_consecutive_fallbacks", 5),
        )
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
        assert peer.cmds[-1].direction == "hold"  # holds station while the plan is on its way
        bus.publish(
            keys.DOWNLINK_PLAN,
            Plan(
                request_id=reqs[0].request_id,
                mission=MISSION.text,
                model="cloud",
                sub_tasks=(
                    SubTask(instruction="turn to the far pillar", done_when="it is centred"),
                    SubTask(instruction="go to it", done_when="it fills the view"),
                ),
            ),
        )
        drive(c, peer, Phase.LATENCY)
        clock.advance(500_000_000)
        drive(c, peer, Phase.DONE)
        decisions = bus.sent_on(keys.DECISION)
        assert [d.decision for d in decisions] == ["left", "hold", "forward"]
        assert [d.sub_task_index for d in decisions] == [0, 0, 1]
        assert all(d.model == "scripted" and d.latency_ms > 0 and not d.fallback for d in decisions)
        assert peer.cmds[-1].direction == "hold"  # the final stop
        assert not c.holding_clock and peer.holds[-1].hold is False
        statuses = bus.sent_on(keys.MISSION_STATUS)
        assert [(s.status, s.sub_task_index) for s in statuses] == [
            ("running", 0),
            ("running", 1),
            ("success", 1),
        ]
        # the executor saw the mission, the sub-task and the state in its prompt, as quoted data
        user = server.requests[0]["messages"][1]["content"]
        text = user[0]["text"] if isinstance(user, list) else user
        assert (
            f'Mission: "{MISSION.text}"' in text
            and 'Current sub-task (1 of 2): "turn to the far pillar"' in text
        )
        assert "depth 1.50 m" in text
        assert isinstance(user, list) and user[1]["image_url"]["url"].startswith("data:image/jpeg;base64,")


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
        bus.publish(
            keys.DOWNLINK_PLAN,
            Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="go"),)),
        )
        for _ in range(3):
            drive(c, peer, Phase.LATENCY)
            clock.advance(500_000_000)
        drive(c, peer, Phase.DONE)
        ds = bus.sent_on(keys.DECISION)
        assert [d.fallback for d in ds] == [True] * 3 and all(d.decision == "hold" for d in ds)
        assert ds[0].fallback_reason == reason
        assert server.count("decision") == 6  # each step: the call and its one repair retry
        assert _fallback_count(reason) - before == 3
        assert (
            c.current is not None and c.current.status == "failure" and "consecutive" in c.current.end_reason
        )
        assert {m.direction for m in peer.cmds} == {"hold"}


def test_dead_model_server_is_an_outage_that_ends_with_the_endpoint_in_the_reason() -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    c, bus, clock, peer = make(
        url, mode="sbm", max_consecutive_fallbacks=2, brain_outage_abort_s=4.0, brain_retry_s=1.0
    )
    peer.state(0)
    bus.publish(keys.MISSION, MISSION)
    for _ in range(200):
        if c.poll() is Phase.DONE:
            break
        if not c.holding_clock:
            peer.state(peer.seq + 1 if (peer.seq + 1) % 5 == 0 else None)
            clock.advance(100_000_000)
    ds = bus.sent_on(keys.DECISION)
    assert len(ds) >= 2 and all(
        d.fallback and d.fallback_reason == "model_connect" and d.decision == "hold" for d in ds
    )
    end = bus.sent_on(keys.MISSION_STATUS)[-1]
    assert end.status == "failure" and end.reason.startswith("executor model unreachable for 4 s")
    assert f"no connection to {url}" in end.reason


def test_realtime_mode_never_holds_the_clock_and_raw_frames_work() -> None:
    with ChatServer(lambda role, body: decision_json("backward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm", lockstep=False, frame_topic="raw")
        peer.state(None)
        bus.publish(
            keys.CAMERA_RAW,
            CameraFrame(seq=4, state_seq=1, width=8, height=6, encoding="bgr8", data=bytes(144)),
        )
        bus.publish(keys.MISSION, MISSION)
        assert c.poll() is Phase.LATENCY
        clock.advance(500_000_000)
        c.poll()
        c.close()
        d = bus.sent_on(keys.DECISION)[0]
        assert d.decision == "backward" and d.frame_seq == 4 and not d.fallback
        # Real time: no hold ever; the simulator's start hold released once, and again on close.
        assert all(not h.hold for h in bus.sent_on(keys.SIM_HOLD)) and len(bus.sent_on(keys.SIM_HOLD)) == 2
        sent = server.requests[0]["messages"][1]["content"][1]["image_url"]["url"]
        assert sent.startswith("data:image/jpeg;base64,")  # raw bgr8 was encoded for the model


def test_undecodable_frames_are_counted_rejections_of_the_frame_topic() -> None:
    with ChatServer(lambda role, body: decision_json("forward")) as server:
        c, bus, clock, peer = make(server.base_url, mode="sbm")
        bus.publish(
            keys.CAMERA_ENHANCED, EnhancedFrame(seq=9, state_seq=3, width=64, height=48, data=b"PNG?")
        )
        before = bus.rejected
        c.poll()
        assert bus.rejected - before == 1


@pytest.mark.parametrize(
    "field, value",
    [
        ("plan_timeout_s", 0.0),
        ("brain_outage_abort_s", 0.0),
        ("snapshot_quality", 0),
        ("think_latency_s", -1.0),
        ("frames_kept", 0),
        ("participant", "cerebelum"),
        ("link_participant", "link"),
    ],
)
def test_invalid_config_is_a_clear_error(field: str, value: object) -> None:
    from shared.config import load

    with pytest.raises(ConfigError, match=field):
        load(CerebellumConfig, "cerebellum", env={}, overrides=[f"{field}={value!r}".replace("'", '"')])
    with pytest.raises(ConfigError, match="max_steps"):
        load(CerebellumConfig, "cerebellum", env={}, overrides=["rules.max_steps=0"])


def test_bad_config_exits_2() -> None:
    for module in ("services.cerebellum", "services.brain_gateway"):
        r = subprocess.run(
            [sys.executable, "-m", module, "--set", "vlm.base_url=ftp://x"],
            capture_output=True,
            timeout=60,
            cwd=REPO,
        )
        assert r.returncode == 2 and b"vlm.base_url" in r.stderr


def _events(event: str) -> float:
    return STATE_EVENTS.labels(event)._value.get()


def test_the_state_file_is_written_each_step_and_a_new_instance_resumes_from_it(tmp_path: Any) -> None:
    script = scripted(decision_json("left"), decision_json("forward", mission_done=True))
    with ChatServer(lambda role, body: next(script)) as server:
        c, bus, clock, peer = make(server.base_url, state_dir=str(tmp_path))
        peer.state(0)
        bus.publish(keys.MISSION, MISSION)
        c.poll()
        bus.publish(
            keys.DOWNLINK_PLAN,
            Plan(request_id=1, mission=MISSION.text, sub_tasks=(SubTask(instruction="go"),)),
        )
        drive(c, peer, Phase.LATENCY)
        clock.advance(500_000_000)
        drive(c, peer, Phase.READY)
        assert state_path(str(tmp_path)).is_file() and not list(tmp_path.glob(".*tmp"))
        c.close()
        resumed = _events("resumed")
        # The same vehicle and key prefix, a new process: it goes on with the mission, no new plan asked.
        again = Cerebellum(c.config, bus, clock)
        _made.append(again)
        assert _events("resumed") - resumed == 1
        n_requests = len(bus.sent_on(keys.UPLINK_PLAN_REQUEST))
        drive(again, peer, Phase.LATENCY)
        clock.advance(500_000_000)
        drive(again, peer, Phase.DONE)
        ds = bus.sent_on(keys.DECISION)
        assert [d.step for d in ds] == [1, 2] and ds[1].mission_done
        assert len(bus.sent_on(keys.UPLINK_PLAN_REQUEST)) == n_requests
    # A corrupt file is counted and ignored: the cerebellum starts without memory.
    state_path(str(tmp_path)).write_text("{not json")
    unreadable = _events("unreadable")
    fresh = Cerebellum(c.config, MemoryBus(), SimClock(), executor=object())
    assert fresh.phase is Phase.IDLE and _events("unreadable") - unreadable == 1


def test_the_state_file_round_trips_a_full_run(tmp_path: Any) -> None:
    from services.cerebellum.logic import MissionRun, SavedRun, StepContext
    from services.cerebellum.state import load_state, save_state
    from shared.messages import ModelDecision

    run = MissionRun(dataclasses.replace(MISSION, text="ö" * 2000), Rules(history_len=50))
    run.accept_plan(
        Plan(
            request_id=1,
            mission=run.mission.text,
            sub_tasks=tuple(SubTask(instruction="i" * 1024, done_when="d" * 1024) for _ in range(64)),
        )
    )
    for k in range(60):
        run.on_model(ModelDecision(reasoning="r" * 4000, decision="left"), StepContext(stamp_ns=k, cmd_id=k))
    saved = dataclasses.replace(run.saved("auv0/p"), cmd_id=60, request_id=3, pending_request=-1)
    path = state_path(str(tmp_path))
    save_state(path, saved)
    assert load_state(path) == saved and isinstance(saved, SavedRun)
