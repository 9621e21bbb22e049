"""`uvla faults`: real missions with one injected fault each, and what happened.

Each run is the case-study mission on the local multi-process stack (lockstep unless the fault
says otherwise). At a step drawn from the seed the injector does its fault to the real process
(SIGKILL, SIGSTOP/SIGCONT) or starts the stack with a broken neighbour (the model server's fault
knobs). Afterwards it reads the recording and the services' log and reports, per fault:

- outcome and reason (success, a safe failure with its reason, or an error);
- time to zero thrust: in lockstep the simulator never integrates a step without a fresh command
  for it, so the vehicle is never driven by a stale command (0 ms by construction; we count the
  steps the simulator advanced while the controller was down, which must be 0); in real time the
  simulator's watchdog zeroes the thrusters, and the age it logged is the figure;
- records lost: decisions and motion statuses the runner received (on its own subscription) that
  are missing from the recording up to the moment of the fault.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import random
import re
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from services.mission.runner import MissionOptions, MissionResult, Watch, run_mission
from services.recorder.mcap_log import read_recording
from shared import keys
from shared.scenario import load_scenario

# name -> (action, target): kill / stop a service, or start the stack with config faults ("svc.key=value,...")
FAULTS: dict[str, tuple[str, str]] = {
    "kill_camera": ("kill", "camera"),
    "kill_enhance": ("kill", "enhance"),
    "kill_mpc": ("kill", "mpc"),
    "kill_cerebellum": ("kill", "cerebellum"),
    "kill_brain_gateway": ("kill", "brain_gateway"),
    "kill_link_emu": ("kill", "link_emu"),
    "kill_heuristic_vlm": ("kill", "heuristic_vlm"),
    "kill_recorder": ("kill", "recorder"),
    "kill_router": ("kill", "router"),
    "freeze_cerebellum": ("stop", "cerebellum"),
    "freeze_mpc": ("stop", "mpc"),
    "link_cut": ("stop", "link_emu"),
    "camera_stops": ("stop", "camera"),
    "model_500s": ("config", "heuristic_vlm.faults.fail_rate=0.5"),
    "model_timeouts": (
        "config",
        "heuristic_vlm.faults.delay_s=3.0,heuristic_vlm.faults.fail_rate=0.5,cerebellum.vlm.timeout_s=1.0",
    ),
    "model_garbage": ("config", "heuristic_vlm.faults.garbage_rate=0.5"),
    "realtime_kill_mpc": ("kill", "mpc"),
}
FREEZE_WALL_S = 4.0


@dataclasses.dataclass
class FaultOutcome:
    fault: str
    status: str
    reason: str
    injected_at_step: int
    zero_thrust_ms: float | None
    steps_without_controller: int | None
    decisions_lost: int
    statuses_lost: int
    wall_s: float

    def row(self) -> str:
        z = "n/a" if self.zero_thrust_ms is None else f"{self.zero_thrust_ms:.0f}"
        s = "n/a" if self.steps_without_controller is None else str(self.steps_without_controller)
        return (
            f"| {self.fault} | step {self.injected_at_step} | {z} | {s} | {self.status}: {self.reason[:90]} | "
            f"{self.decisions_lost} / {self.statuses_lost} |"
        )


class Injector:
    """An `on_tick` hook: at decision `at_step`, does the fault once (and undoes a freeze later)."""

    def __init__(self, action: str, target: str, at_step: int) -> None:
        self.action = action
        self.target = target
        self.at_step = at_step
        self.done_at_wall: float | None = None
        self.resumed = False
        self.pid: int | None = None
        self.received_decisions = 0
        self.sim_s_at_fault: float | None = None

    def __call__(self, w: Watch) -> None:
        if self.done_at_wall is None:
            if len(w.decisions) < self.at_step or self.action == "config":
                return
            self.pid = w.launcher.pids().get(self.target)
            if self.pid is None:
                return
            self.received_decisions = len(w.decisions)
            self.sim_s_at_fault = (w.nav.stamp_ns / 1e9) if w.nav else None
            os.kill(self.pid, signal.SIGKILL if self.action == "kill" else signal.SIGSTOP)
            self.done_at_wall = time.monotonic()
        elif (
            self.action == "stop"
            and not self.resumed
            and time.monotonic() - self.done_at_wall > FREEZE_WALL_S
        ):
            assert self.pid is not None
            os.kill(self.pid, signal.SIGCONT)
            self.resumed = True


def run_fault(name: str, seed: int, out_dir: Path) -> FaultOutcome:
    action, target = FAULTS[name]
    rng = random.Random(f"{seed}:{name}")
    at_step = rng.randint(2, 6)
    sc = load_scenario("case_study")
    report_dir = out_dir / name
    extra: dict[str, list[str]] = {"sim": ["stall_fail_s=30.0"]}
    if action == "config":
        for item in target.split(","):
            svc, kv = item.split(".", 1)
            extra.setdefault(svc, []).append(kv)
        extra.setdefault("heuristic_vlm", []).append(f"faults.seed={seed}")
        at_step = 0
    opts = MissionOptions(
        text=sc.mission,
        report_dir=str(report_dir),
        lockstep=not name.startswith("realtime"),
        wall_limit_s=150.0,
        extra=extra,
    )
    injector = Injector(action, target, at_step)
    with open(os.devnull, "w") as quiet:
        result = run_mission(opts, out=quiet, on_tick=injector)
    return assess(name, result, injector, report_dir)


def assess(name: str, result: MissionResult, inj: Injector, report_dir: Path) -> FaultOutcome:
    recording = report_dir / "mission.mcap"
    records = read_recording(recording) if recording.exists() else []
    decisions = [r for r in records if r.registry_topic is keys.DECISION]
    statuses = [r for r in records if r.registry_topic is keys.MOTION_STATUS]
    jsonl = report_dir / "mission.decisions.jsonl"
    logged = len(jsonl.read_text().splitlines()) if jsonl.exists() else 0
    decisions_lost = max(0, inj.received_decisions - min(len(decisions), logged))
    # Statuses up to the fault: every cmd that the runner saw decided must have its done status recorded.
    done_ids = {r.data["cmd_id"] for r in statuses if r.data.get("done")}
    decided = [r.data["cmd_id"] for r in decisions[: inj.received_decisions] if r.data.get("cmd_id", -1) >= 0]
    statuses_lost = sum(
        1 for c in decided[:-1] if c not in done_ids
    )  # the last may still be running at the fault
    zero_ms, steps_without = _thrust_figures(name, records, report_dir)
    return FaultOutcome(
        name,
        result.status,
        result.reason,
        inj.at_step,
        zero_ms,
        steps_without,
        decisions_lost,
        statuses_lost,
        result.wall_s,
    )


def _thrust_figures(name: str, records: list, report_dir: Path) -> tuple[float | None, int | None]:
    """(time to zero thrust in ms, sim steps integrated without a command for them)."""
    log_path = report_dir / "services.log"
    text = log_path.read_text(errors="replace") if log_path.exists() else ""
    if name.startswith("realtime"):
        # The first zeroing after the kill (one at the mission's start, when the clock is released
        # before the first answer, is not the fault's).
        killed = text.find(f"{FAULTS[name][1]} exited with code")
        after = text[killed:] if killed >= 0 else ""
        ages = [float(a) for a in re.findall(r"thruster command stale; zeroing age_s=([0-9.]+)", after)]
        return (1000 * ages[0] if ages else None), None
    # Lockstep: every NavState k+1 must follow a ThrusterCmd answering k.
    answered = {r.data["state_seq"] for r in records if r.registry_topic is keys.THRUSTERS_CMD}
    seqs = sorted({r.data["seq"] for r in records if r.registry_topic is keys.NAV_STATE})
    if not seqs or not answered:
        return None, None
    # Only where the recording holds the previous state (a restarting recorder leaves gaps).
    have = set(seqs)
    without = sum(1 for k in seqs[1:] if (k - 1) in have and (k - 1) not in answered)
    return 0.0, without


def table(outcomes: Sequence[FaultOutcome]) -> str:
    lines = [
        "| fault | injected | time to zero thrust (ms) | sim steps without a command | outcome"
        " | records lost (decisions / statuses) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    return "\n".join(lines + [o.row() for o in outcomes]) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla faults", description="Fault injection on real missions")
    p.add_argument("--faults", default="all", help=f"comma-separated; of: {', '.join(FAULTS)}")
    p.add_argument("--seed", type=int, default=1, help="seed of the injection times and the model faults")
    p.add_argument("--out", default="out/faults", help="directory for each case's report and the table")
    args = p.parse_args(argv)
    names = list(FAULTS) if args.faults == "all" else [f for f in args.faults.split(",") if f]
    bad = [n for n in names if n not in FAULTS]
    if bad:
        print(f"unknown fault {bad[0]!r}", file=sys.stderr)
        return 2
    out = Path(args.out)
    outcomes = []
    for n in names:
        o = run_fault(n, args.seed, out)
        print(o.row(), flush=True)
        outcomes.append(o)
    (out / "faults.md").write_text(table(outcomes))
    (out / "faults.json").write_text(json.dumps([dataclasses.asdict(o) for o in outcomes], indent=2))
    print(table(outcomes))
    return 0
