"""How fast a killed cerebellum is deciding again: `restart_to_first_decision_s` (target <= 3 s).

A real cerebellum process (lockstep, sim clock, its state kept in a state dir) runs a mission
against the embedded model server (a real HTTP process) over a real Zenoh router; the bench plays
the simulator, the camera, the MPC and the link with the cloud brain (a plan answered at once).
After a few decisions it is killed with SIGKILL and started again with the same configuration,
as the launcher does; the figure is the wall time from the kill to the first decision of the new
process (its start-up, the bus, the state file, a fresh frame, one model call, the think time).
Before the cerebellum kept its state this took a new plan over the link: 78.9 s in issue 21's run.
Median of TRIALS kills; the machine's load shows in the spread (say so when quoting it).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from bench.bench_brain import REPO, free_port, pillars_jpeg, start_model_server, start_router, stop
from bench.common import median, record
from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import (
    Decision,
    EnhancedFrame,
    Mission,
    MotionStatus,
    NavState,
    Plan,
    SimClock,
    SubTask,
)

TRIALS = 5
DECISIONS_BEFORE_KILL = 3
STEP_NS = 20_000_000
MISSION = Mission(mission_id=1, text="go to the farthest pillar and avoid the middle one")
PLAN = (
    SubTask(instruction="turn to face the farthest pillar", done_when="it is centred"),
    SubTask(
        instruction="go to the farthest pillar, keeping clear of the middle one",
        done_when="it fills the view",
    ),
)


class World:
    """Simulator, camera, MPC and link as the cerebellum sees them (lockstep: time runs when not held)."""

    def __init__(self, bus: ZenohBus) -> None:
        self.bus = bus
        self.seq = 0
        self.held = False
        self.last_resend = 0.0
        self.jpeg = pillars_jpeg(320, 240)
        self.holds = bus.subscribe(keys.SIM_HOLD)
        self.cmds = bus.subscribe(keys.MOTION_CMD)
        self.requests = bus.subscribe(keys.UPLINK_PLAN_REQUEST)
        self.decisions_in = bus.subscribe(keys.DECISION)
        self.decisions: list[tuple[float, Decision]] = []

    def tick(self) -> None:
        b = self.bus
        for h in self.holds.drain():
            if h.participant != "cerebellum":
                continue
            self.held = h.hold and h.at_step < 0
            if self.held:
                b.publish(
                    keys.SIM_CLOCK,
                    SimClock(stamp_ns=self.seq * STEP_NS, step=self.seq, mode="lockstep", paused=True),
                )
        for c in self.cmds.drain():
            b.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=c.cmd_id, phase="idle", done=True))
        for r in self.requests.drain():
            b.publish(
                keys.DOWNLINK_PLAN,
                Plan(request_id=r.request_id, mission=r.mission, sub_tasks=PLAN, model="bench"),
            )
        now = time.perf_counter()
        self.decisions.extend((now, d) for d in self.decisions_in.drain())
        if self.held:
            if (
                now - self.last_resend > 0.5
            ):  # as the simulator does while held: a late joiner still gets time
                self.last_resend = now
                self._state(paused=True)
            return
        self.seq += 1
        self._state(paused=False)

    def _state(self, paused: bool) -> None:
        b, k = self.bus, self.seq
        b.publish(
            keys.NAV_STATE,
            NavState(
                stamp_ns=k * STEP_NS,
                seq=k,
                position_ned_m=(0.0, 0.0, 1.5),
                euler_rad=(0.0, 0.0, 0.0),
                velocity_body_mps=(0.0, 0.0, 0.0),
                angular_velocity_body_radps=(0.0, 0.0, 0.0),
                depth_m=1.5,
            ),
        )
        b.publish(keys.SIM_CLOCK, SimClock(stamp_ns=k * STEP_NS, step=k, mode="lockstep", paused=paused))
        if k % 5 == 0 and not paused:
            b.publish(
                keys.CAMERA_ENHANCED,
                EnhancedFrame(
                    stamp_ns=k * STEP_NS, seq=k // 5, state_seq=k, width=320, height=240, data=self.jpeg
                ),
            )

    def run_until(self, n_decisions: int, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.tick()
            if len(self.decisions) >= n_decisions:
                return True
            time.sleep(0.004)
        return False


def start_cerebellum(
    router_port: int, prefix: str, model_url: str, state_dir: Path
) -> subprocess.Popen[bytes]:
    sets = [
        f'bus.connect=["tcp/127.0.0.1:{router_port}"]',
        f'bus.key_prefix="{prefix}"',
        'clock="sim"',
        "lockstep=true",
        "frame_decimation_steps=5",
        "frame_wait_s=2.0",
        "think_latency_s=0.5",
        f'vlm.base_url="{model_url}"',
        "vlm.retries=0",
        f'state_dir="{state_dir}"',
        'log_level="WARNING"',
        "snapshot_wait_s=0.0",
    ]
    args = [a for s in sets for a in ("--set", s)]
    return subprocess.Popen(
        [sys.executable, "-m", "services.cerebellum", *args],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def trial(router_port: int, model_url: str, tmp: Path) -> float:
    prefix = "bench" + uuid.uuid4().hex[:8]
    state_dir = tmp / prefix
    cfg = BusConfig(connect=(f"tcp/127.0.0.1:{router_port}",), key_prefix=prefix)
    with ZenohBus.open(cfg) as bus:
        world = World(bus)
        proc = start_cerebellum(router_port, prefix, model_url, state_dir)
        try:
            deadline = time.monotonic() + 60
            while "cerebellum" not in bus.alive_services(0.2):
                world.tick()
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError("the cerebellum did not start")
            bus.publish(keys.MISSION, MISSION)
            if not world.run_until(DECISIONS_BEFORE_KILL, 60):
                raise RuntimeError("no decisions before the kill")
            proc.kill()  # SIGKILL: no chance to save anything more
            t_kill = time.perf_counter()
            proc.wait(10)
            seen = len(world.decisions)
            proc = start_cerebellum(router_port, prefix, model_url, state_dir)
            if not world.run_until(seen + 1, 60):
                raise RuntimeError("no decision after the restart")
            t_first, d = world.decisions[seen]
            if d.step != world.decisions[seen - 1][1].step + 1:
                raise RuntimeError(
                    f"step numbers did not continue: {world.decisions[seen - 1][1].step} -> {d.step}"
                )
            if d.fallback or d.sub_task_index != world.decisions[seen - 1][1].sub_task_index + (
                1 if world.decisions[seen - 1][1].sub_task_done else 0
            ):
                raise RuntimeError(
                    f"the first decision after the restart is not the model's on the same plan: {d}"
                )
            return t_first - t_kill
        finally:
            stop(proc)


def main() -> None:
    router_port, model_port = free_port(), free_port()
    router = start_router(router_port)
    server = start_model_server(router_port, model_port)
    try:
        with tempfile.TemporaryDirectory(prefix="uvla-restart-") as tmp:
            times = [
                trial(router_port, f"http://127.0.0.1:{model_port}/v1", Path(tmp)) for _ in range(TRIALS)
            ]
    finally:
        stop(server)
        stop(router)
    print(f"  restart to first decision (s): {', '.join(f'{t:.2f}' for t in times)}")
    record(
        {
            "restart_to_first_decision_s": (median(times), "s"),
            "restart_to_first_decision_s_max": (max(times), "s"),
        }
    )


if __name__ == "__main__":
    main()
