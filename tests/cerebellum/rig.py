"""The cerebellum's step machine with its world played by the test: no bus, no HTTP, no sleeps.

`Rig` feeds `StepMachine.poll()` what the simulator and the MPC would send in answer to what the
machine did in the previous pass (a pause ack for each hold, a done status for each motion
command), moves the sim clock and a fake wall clock by hand, and answers each `AskModel` with a
scripted model (a function of the question).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from typing import Any

import cv2
import numpy as np

from services.cerebellum.config import CerebellumConfig
from services.cerebellum.logic import (
    Action,
    Answer,
    AskModel,
    Inputs,
    Note,
    Phase,
    RejectFrame,
    Save,
    Send,
    StepMachine,
)
from shared.clock import SimClock
from shared.messages import (
    ClockHold,
    Decision,
    EnhancedFrame,
    LinkState,
    Mission,
    MissionStatus,
    ModelDecision,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    PlanRequest,
    SubTask,
    VehicleStatus,
)
from shared.messages import SimClock as SimClockMsg
from shared.motion import Direction, VelocityLevel
from shared.wire import Message

MISSION = Mission(mission_id=7, text="go to the farthest pillar and avoid the middle one")
STEP_NS = 20_000_000
Model = Callable[[AskModel], Answer]


def jpeg(w: int = 64, h: int = 48) -> bytes:
    img = np.full((h, w, 3), 40, np.uint8)
    cv2.circle(img, (w // 2, h // 2), 6, (0, 220, 255), -1)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return bytes(buf.tobytes())


JPEG = jpeg()


def says(decision: Direction = "forward", velocity: VelocityLevel = "low", **kw: Any) -> Answer:
    return Answer(
        decision=ModelDecision(
            decision=decision, velocity=velocity, reasoning=kw.pop("reasoning", "seen"), **kw
        ),
        model="scripted",
        latency_ms=kw.pop("latency_ms", 40.0),
    )


def script(*answers: Answer) -> Model:
    """A model that gives these answers in turn, then the last one for ever."""
    it: Iterator[Answer] = iter(answers)
    last = [answers[-1]]

    def model(q: AskModel) -> Answer:
        a = next(it, None)
        if a is None:
            return last[0]
        last[0] = a
        return a

    return model


def plan_for(req: PlanRequest, *instructions: str, **kw: Any) -> Plan:
    subs = tuple(SubTask(instruction=i, done_when="") for i in instructions)
    return Plan(request_id=req.request_id, mission=req.mission, sub_tasks=subs, **kw)


class Wall:
    """A wall clock that moves only when told."""

    def __init__(self) -> None:
        self.ns = 5_000_000_000

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += int(s * 1e9)


@dataclasses.dataclass
class Rig:
    config: CerebellumConfig
    model: Model = dataclasses.field(default_factory=lambda: script(says()))
    ack: bool = True  # the simulator acks each hold with SimClock(paused)
    answer_motion: bool = True  # the MPC reports each motion command done

    def __post_init__(self) -> None:
        self.clock = SimClock(start_ns=1_000_000_000)
        self.wall = Wall()
        self.m = StepMachine(self.config, self.clock, self.wall, identity="auv0/")
        self.seq = 0
        self.actions: list[Action] = []
        self.asks: list[AskModel] = []
        self._replies: dict[str, list[Any]] = {"clock": [], "statuses": []}
        self._next: dict[str, list[Any]] = {
            "frames": [],
            "missions": [],
            "plans": [],
            "compact_plans": [],
            "shore_missions": [],
        }
        self._nav: NavState | None = None
        self.link: LinkState | None = None  # the link state handed in on the next poll
        self.vehicle: VehicleStatus | None = None  # the next poll's vehicle/status (a bridge's), then None

    @classmethod
    def make(
        cls, model: Model | None = None, ack: bool = True, answer_motion: bool = True, **cfg: Any
    ) -> Rig:
        fields: dict[str, Any] = dict(
            think_latency_s=0.5, frame_wait_s=0.05, pause_ack_timeout_s=0.1, snapshot_wait_s=0.0
        )
        return cls(CerebellumConfig(**{**fields, **cfg}), model or script(says()), ack, answer_motion)

    # -- what the world sends
    def give(self, **items: Any) -> None:
        for k, v in items.items():
            self._next[k].extend(v if isinstance(v, list) else [v])

    def state(self, frame_state_seq: int | None = None, data: bytes | None = None) -> None:
        """One sim step: a NavState (and optionally a frame rendered at some state seq)."""
        self.seq += 1
        self.clock.advance(STEP_NS)
        self._nav = NavState(
            stamp_ns=self.clock.now_ns(),
            seq=self.seq,
            position_ned_m=(0.1 * self.seq, 0.0, 1.5),
            euler_rad=(0.0, 0.0, 0.0),
            velocity_body_mps=(0.0, 0.0, 0.0),
            angular_velocity_body_radps=(0.0, 0.0, 0.0),
            depth_m=1.5,
        )
        if frame_state_seq is not None:
            self.give(frames=self.frame(frame_state_seq, data))

    def frame(self, state_seq: int, data: bytes | None = None, seq: int | None = None) -> EnhancedFrame:
        return EnhancedFrame(
            stamp_ns=self.clock.now_ns(),
            seq=self.seq if seq is None else seq,
            state_seq=state_seq,
            width=64,
            height=48,
            data=JPEG if data is None else data,
        )

    def ack_late(self, msg: SimClockMsg) -> None:
        """A pause ack that comes on its own (the simulator was slow to answer a hold)."""
        self._replies["clock"].append(msg)

    # -- one pass
    def poll(self) -> Phase:
        inputs = Inputs(
            frames=self._next["frames"],
            nav=self._nav,
            missions=self._next["missions"],
            plans=self._next["plans"],
            clock=self._replies["clock"],
            statuses=self._replies["statuses"],
            compact_plans=self._next["compact_plans"],
            shore_missions=self._next["shore_missions"],
            link=self.link,
            vehicle=self.vehicle,
        )
        self.vehicle = None
        self._next = {"frames": [], "missions": [], "plans": [], "compact_plans": [], "shore_missions": []}
        self._replies = {"clock": [], "statuses": []}
        self._nav = None
        self.link = None
        out = self.m.poll(inputs)
        while out and isinstance(out[-1], AskModel):
            self._record(out)
            self.asks.append(out[-1])
            out = self.m.answer(self.model(out[-1]))
        self._record(out)
        return self.m.phase

    def _record(self, out: list[Action]) -> None:
        self.actions.extend(out)
        for a in out:
            if isinstance(a, Send) and isinstance(a.msg, ClockHold) and a.msg.hold and self.ack:
                step = self.seq if a.msg.at_step < 0 else a.msg.at_step
                self._replies["clock"].append(
                    SimClockMsg(stamp_ns=self.clock.now_ns(), step=step, mode="lockstep", paused=True)
                )
            if isinstance(a, Send) and isinstance(a.msg, MotionCmd) and self.answer_motion:
                self._replies["statuses"].append(MotionStatus(cmd_id=a.msg.cmd_id, phase="idle", done=True))

    def drive(self, until: Phase, max_polls: int = 400, frame_every: int = 5, advance_s: float = 0.0) -> None:
        """Poll, stepping the sim (one state a poll, a frame every `frame_every` steps) until a phase is reached."""
        for _ in range(max_polls):
            if self.poll() is until:
                return
            if not self.m.holding_clock:  # in lockstep the sim does not advance while held
                self.state(self.seq + 1 if (self.seq + 1) % frame_every == 0 else None)
                if advance_s:
                    self.clock.advance(int(advance_s * 1e9))
        raise AssertionError(f"phase {until} not reached; at {self.m.phase}")

    # -- what the machine did
    def sent(self, cls: type[Message]) -> list[Any]:
        return [a.msg for a in self.actions if isinstance(a, Send) and isinstance(a.msg, cls)]

    @property
    def decisions(self) -> list[Decision]:
        return self.sent(Decision)

    @property
    def holds(self) -> list[ClockHold]:
        return self.sent(ClockHold)

    @property
    def motions(self) -> list[MotionCmd]:
        return self.sent(MotionCmd)

    @property
    def requests(self) -> list[PlanRequest]:
        return self.sent(PlanRequest)

    @property
    def statuses(self) -> list[MissionStatus]:
        return self.sent(MissionStatus)

    def notes(self, count: str = "") -> list[Note]:
        return [a for a in self.actions if isinstance(a, Note) and (not count or a.count == count)]

    @property
    def rejected(self) -> list[RejectFrame]:
        return [a for a in self.actions if isinstance(a, RejectFrame)]

    @property
    def saves(self) -> list[Save]:
        return [a for a in self.actions if isinstance(a, Save)]
