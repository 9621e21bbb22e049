"""The cerebellum's neighbours over a real bus, played by a test: simulator, camera, MPC and the link.

Publishes NavState and (every `decimation` steps) an EnhancedFrame while the clock is not held,
acknowledges ClockHold with SimClock(paused), answers each MotionCmd with MotionStatus(done), and
carries plan requests up and plans down between the vehicle's and the shore's keys (the link).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from shared import keys
from shared.bus import Bus
from shared.messages import (
    Decision,
    EnhancedFrame,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    PlanRequest,
    SimClock,
)


def pillar_jpeg(w: int = 160, h: int = 120) -> bytes:
    img = np.full((h, w, 3), (90, 70, 30), np.uint8)
    cv2.rectangle(img, (w // 2 - 6, 10), (w // 2 + 6, h - 10), (0, 220, 255), -1)  # a yellow pillar ahead
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return bytes(buf.tobytes())


@dataclass
class VehiclePeer:
    bus: Bus
    decimation: int = 5
    link: bool = True  # carry plan requests/plans between vehicle and shore keys
    seq: int = 0
    held: bool = False
    decisions: list[Decision] = field(default_factory=list)
    cmds: list[MotionCmd] = field(default_factory=list)
    requests: list[PlanRequest] = field(default_factory=list)
    plans: list[Plan] = field(default_factory=list)

    def __post_init__(self) -> None:
        b = self.bus
        self._holds = b.subscribe(keys.SIM_HOLD)
        self._cmds = b.subscribe(keys.MOTION_CMD)
        self._decisions = b.subscribe(keys.DECISION)
        self._up = b.subscribe(keys.UPLINK_PLAN_REQUEST)
        self._shore_plans = b.subscribe(keys.SHORE_PLAN)
        self._jpeg = pillar_jpeg()

    def tick(self) -> None:
        b = self.bus
        for h in self._holds.drain():
            self.held = h.hold
            if h.hold:
                b.publish(keys.SIM_CLOCK, SimClock(step=self.seq, mode="lockstep", paused=True))
        for c in self._cmds.drain():
            self.cmds.append(c)
            b.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=c.cmd_id, phase="idle", done=True))
        for r in self._up.drain():
            self.requests.append(r)
            if self.link:
                b.publish(keys.SHORE_PLAN_REQUEST, r)
        for p in self._shore_plans.drain():
            self.plans.append(p)
            if self.link:
                b.publish(keys.DOWNLINK_PLAN, p)
        self.decisions.extend(self._decisions.drain())
        if not self.held:
            self.seq += 1
            b.publish(
                keys.NAV_STATE,
                NavState(
                    seq=self.seq,
                    position_ned_m=(0.0, 0.0, 1.5),
                    euler_rad=(0.0, 0.0, 0.0),
                    velocity_body_mps=(0.0, 0.0, 0.0),
                    angular_velocity_body_radps=(0.0, 0.0, 0.0),
                    depth_m=1.5,
                ),
            )
            b.publish(keys.SIM_CLOCK, SimClock(step=self.seq, mode="lockstep", paused=False))
            if self.seq % self.decimation == 0:
                b.publish(
                    keys.CAMERA_ENHANCED,
                    EnhancedFrame(
                        seq=self.seq // self.decimation,
                        state_seq=self.seq,
                        width=160,
                        height=120,
                        data=self._jpeg,
                    ),
                )

    def run_until(
        self, done: Callable[[VehiclePeer], bool], timeout_s: float, period_s: float = 0.01
    ) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.tick()
            if done(self):
                return True
            time.sleep(period_s)
        return False
