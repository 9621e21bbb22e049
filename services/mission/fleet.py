"""`uvla fleet`: several vehicles on one shore - one router, one model server, one brain gateway.

Each vehicle is a whole vehicle stack of its own (simulator with its own clock, MPC, camera,
enhance, cerebellum, link emulator with the surfacing windows of its scenario, recorder), started
by its own supervisor under its own vehicle id (`auv0`, `auv1`, ...: its own key space
`uvla/{v}/**` and `uvla/shore/{v}/**`) on the shared router; the shore side (the stack's
`heuristic_vlm` and `brain_gateway`, vehicle id `shore`) is started once. The gateway serves every
vehicle with `workers` = the number of vehicles (services/brain_gateway/fair.py); every
cerebellum asks the one model server too. Each vehicle gets its mission as `uvla mission` would
give it, and ends as `uvla mission` ends; the outcome of every vehicle goes to `fleet.json` and
`fleet.md`, its recording and report to `<report>/<vehicle>/`. In lockstep each vehicle's time is
its own simulator's, so a vehicle's outcome is that of its single-vehicle run with the same
scenario and seed however busy the shared gateway is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from services.launcher.stack import DEFAULT_STACK, StackError, check_stack, load_stack
from services.launcher.supervisor import Launcher, LaunchOptions, free_port
from services.mission.runner import (
    MISSION_ID,
    MissionOptions,
    Progress,
    _declared_failure,
    _q,
    _recovery,
    overrides,
)
from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import Episode, Mission
from shared.runtime import EXIT_CONFIG, EXIT_FAILURE, EXIT_OK
from shared.scenario import load_scenario

SHORE_SERVICES = ("heuristic_vlm", "brain_gateway")  # started once, for every vehicle
SHORE_ID = "shore"  # the vehicle id of the shore services' own keys (their health tokens)
DECLARED_DONE_GRACE_S = 5.0


@dataclasses.dataclass(kw_only=True)
class FleetOptions:
    vehicles: int = 3
    scenarios: tuple[str, ...] = ("case_study",)  # one for every vehicle, or one each
    seeds: tuple[int, ...] = (-1,)  # likewise; -1: the scenario's own
    text: str = ""  # the mission of every vehicle; "": each scenario's own
    report_dir: str = "out/fleet"
    stack_file: str = str(DEFAULT_STACK)
    lockstep: bool = True
    wall_limit_s: float = 900.0
    report: bool = True  # write each vehicle's report.html (the recordings are kept either way)
    prometheus_targets: str = ""
    extra: dict[str, list[str]] = dataclasses.field(default_factory=dict)

    def vehicle_ids(self) -> list[str]:
        return [f"auv{i}" for i in range(self.vehicles)]

    def per_vehicle(self) -> list[tuple[str, str, int]]:
        """(vehicle id, scenario, seed) of each vehicle."""

        def pick(values: tuple, i: int) -> object:
            return values[0] if len(values) == 1 else values[i]

        return [
            (v, str(pick(self.scenarios, i)), int(pick(self.seeds, i)))  # type: ignore[call-overload]
            for i, v in enumerate(self.vehicle_ids())
        ]

    def validate(self) -> None:
        if not 1 <= self.vehicles <= 16:
            raise ValueError("--vehicles must be in [1, 16]")
        for what, values in (("--scenario", self.scenarios), ("--seed", self.seeds)):
            if len(values) not in (1, self.vehicles):
                raise ValueError(
                    f"{what}: give one value for every vehicle or one for each of the {self.vehicles}"
                )


@dataclasses.dataclass
class VehicleResult:
    vehicle: str
    scenario: str
    seed: int
    status: str = "running"
    reason: str = ""
    sim_s: float = 0.0
    decisions: int = 0
    plans: int = 0
    wall_s: float = 0.0
    recording: str = ""
    report: str = ""


class _Prefixed:
    """What a Progress writes, one vehicle's lines prefixed with its id (a shared terminal)."""

    def __init__(self, out: IO[str], vehicle: str, lock: threading.Lock) -> None:
        self.out, self.vehicle, self.lock = out, vehicle, lock
        self._buf = ""

    def isatty(self) -> bool:
        return False

    def write(self, text: str) -> int:
        self._buf += text
        while "\n" in self._buf:
            line, self._buf = self._buf.split("\n", 1)
            with self.lock:
                self.out.write(f"{self.vehicle:>5} | {line}\n")
        return len(text)

    def flush(self) -> None:
        with self.lock:
            self.out.flush()


class _Vehicle:
    """One vehicle's stack, its bus connection and the watch of its mission (as `uvla mission` watches)."""

    def __init__(self, vehicle: str, opts: MissionOptions, launcher: Launcher, progress: Progress) -> None:
        self.id = vehicle
        self.opts = opts
        self.launcher = launcher
        self.progress = progress
        self.result = VehicleResult(vehicle, opts.scenario, opts.seed)
        self.bus: ZenohBus | None = None
        self.episode: Episode | None = None
        self.done_at: float | None = None
        self.started = 0.0

    def connect(self, endpoint: str, prefix: str) -> None:
        self.bus = ZenohBus.open(BusConfig(connect=(endpoint,), vehicle_id=self.id, key_prefix=prefix))
        self.launcher.on_event = _recovery(self.bus, self.opts, self.progress)
        self.episodes = self.bus.subscribe(keys.SIM_EPISODE)
        self.decisions = self.bus.subscribe(keys.DECISION)
        self.statuses = self.bus.subscribe(keys.MISSION_STATUS)
        self.plans = self.bus.subscribe(keys.DOWNLINK_PLAN)
        self.links = self.bus.subscribe(keys.LINK_STATE)
        self.mission = self.bus.publisher(keys.MISSION)

    def hand_out(self) -> None:
        self.mission.put(Mission(mission_id=MISSION_ID, text=self.opts.text))
        self.started = time.monotonic()
        self.progress.started = True

    def step(self, now: float) -> bool:
        """Take in what arrived; True once the vehicle's mission has its outcome."""
        r = self.result
        for d in self.decisions.drain():  # before the verdict: the last decision precedes it on the bus
            r.decisions += 1
            self.progress.decision(d)
            if d.mission_done and self.done_at is None:
                self.done_at = now
        for ep in self.episodes.drain():
            self.episode = ep
            if ep.status != "running":
                r.decisions += len(self.decisions.drain())
                self._end(ep.status, ep.reason, ep.elapsed_s, now)
                return True
        for p in self.plans.drain():
            r.plans += 1
            self.progress.plan(p)
        link = self.links.take()
        if link is not None:
            self.progress.link(link)
        sim_s = self.episode.elapsed_s if self.episode else 0.0
        ended = _declared_failure(self.statuses.drain())
        if ended is not None:
            self._end("failure", ended.reason or "the cerebellum ended the mission", sim_s, now)
            return True
        if self.done_at is not None and now - self.done_at > DECLARED_DONE_GRACE_S:
            self._end(
                "failure",
                "the vehicle declared the mission done, but the success criterion is not met",
                sim_s,
                now,
            )
            return True
        self.launcher.supervise_once()
        return False

    def _end(self, status: str, reason: str, sim_s: float, now: float) -> None:
        r = self.result
        r.status, r.reason, r.sim_s, r.wall_s = status, reason, sim_s, now - self.started
        self.progress.line(
            f"outcome: {status.upper()} - {reason} (sim {sim_s:.1f} s, {r.decisions} decisions)"
        )

    def close(self) -> None:
        self.launcher.on_event = None
        if self.bus is not None:
            self.bus.close()
            self.bus = None


def _fresh(vehicle_dir: Path) -> None:
    """The vehicle's directory without an earlier run's recording: the recorder would add a segment
    to it, and the report would read both runs as one."""
    vehicle_dir.mkdir(parents=True, exist_ok=True)
    for old in (*vehicle_dir.glob("mission*.mcap"), *vehicle_dir.glob("mission.decisions.jsonl")):
        old.unlink()


def _mission_options(o: FleetOptions, vehicle: str, scenario: str, seed: int) -> MissionOptions:
    text = o.text or load_scenario(scenario).mission
    return MissionOptions(
        text=text,
        scenario=scenario,
        seed=seed,
        lockstep=o.lockstep,
        vehicle=vehicle,
        report_dir=str(Path(o.report_dir) / vehicle),
        stack_file=o.stack_file,
        wall_limit_s=o.wall_limit_s,
        extra=o.extra,
    )


def run_fleet(o: FleetOptions, out: IO[str] = sys.stdout) -> tuple[int, list[VehicleResult]]:
    """Start the shore once and every vehicle, run every mission to its end, stop; (exit code, results)."""
    try:
        o.validate()
        stack = load_stack(o.stack_file)
        missing = [s for s in SHORE_SERVICES if s not in stack.names()]
        if missing:
            raise StackError(f"the stack has no {', '.join(missing)}: a fleet needs its shore services")
        shore_stack = stack.select(only=SHORE_SERVICES)
        vehicle_stack = stack.select(without=SHORE_SERVICES)
        plans = [_mission_options(o, v, sc, seed) for v, sc, seed in o.per_vehicle()]
        sets = [overrides(m) for m in plans]
        for m, s in zip(plans, sets, strict=True):
            m.validate()
            check_stack(vehicle_stack, s)
    except ValueError as e:  # ScenarioError, StackError are ValueErrors
        print(f"uvla fleet: {e}", file=sys.stderr)
        return EXIT_CONFIG, []
    report = Path(o.report_dir)
    report.mkdir(parents=True, exist_ok=True)
    prefix = "f" + uuid.uuid4().hex[:8]
    port = free_port()
    model_url = f"http://127.0.0.1:{port}/v1"
    lock = threading.Lock()
    log = open(report / "services.log", "w", encoding="utf-8")  # noqa: SIM115 - closed below (the shore's)
    logs = [log]
    shore_sets = {
        "heuristic_vlm": [f"port={port}", *o.extra.get("heuristic_vlm", [])],
        "brain_gateway": [
            f"vlm.base_url={_q(model_url)}",
            f"workers={o.vehicles}",
            *o.extra.get("brain_gateway", []),
        ],
    }
    shore = Launcher(
        shore_stack,
        LaunchOptions(
            vehicle_id=SHORE_ID,
            key_prefix=prefix,
            router_listen="tcp/127.0.0.1:0",
            overrides=shore_sets,
            log_format="pretty",
        ),
        out=log,
    )
    fleet: list[_Vehicle] = []
    code = EXIT_FAILURE
    try:
        _say(
            out, lock, f"shore: router, {', '.join(SHORE_SERVICES)}; {o.vehicles} vehicles; logs: {log.name}"
        )
        try:
            shore.start()
            for m, s in zip(plans, sets, strict=True):
                state = (Path(m.report_dir) / "cerebellum_state").resolve()
                s["cerebellum"] += [f"vlm.base_url={_q(model_url)}", f"state_dir={_q(str(state))}"]
                _fresh(Path(m.report_dir))
                vlog = open(Path(m.report_dir) / "services.log", "w", encoding="utf-8")  # noqa: SIM115 - closed below
                logs.append(vlog)
                launcher = Launcher(
                    vehicle_stack,
                    LaunchOptions(
                        vehicle_id=m.vehicle,
                        key_prefix=prefix,
                        router=False,
                        connect=shore.endpoint,
                        overrides=s,
                        log_format="pretty",
                    ),
                    out=vlog,
                )
                progress = Progress(_Prefixed(out, m.vehicle, lock), load_scenario(m.scenario))  # type: ignore[arg-type]
                fleet.append(_Vehicle(m.vehicle, m, launcher, progress))
                _say(out, lock, f"{m.vehicle}: starting ({m.scenario}, seed {m.seed})")
                launcher.start()
        except RuntimeError as e:
            print(f"uvla fleet: the fleet did not start: {e}", file=sys.stderr)
            return EXIT_CONFIG, [v.result for v in fleet]
        _write_targets(o.prometheus_targets, [shore, *(v.launcher for v in fleet)])
        for v in fleet:
            v.connect(shore.endpoint, prefix)
        time.sleep(0.2)  # the cerebellums' mission subscriptions reach the router
        for v in fleet:
            v.hand_out()
        code = _watch(fleet, shore, o)
    finally:
        for v in fleet:
            v.close()
            v.launcher.stop()
        shore.stop()
        for fh in logs:
            fh.close()
    results = [v.result for v in fleet]
    for v in fleet:
        rec = Path(v.opts.report_dir) / "mission.mcap"
        if rec.exists():
            v.result.recording = str(rec)
            if o.report:
                from services.mission.report import write_report

                v.result.report = str(
                    write_report(
                        rec, Path(v.opts.report_dir), scenario=v.opts.scenario, title=f"{v.id}: {v.opts.text}"
                    )
                )
    _summary(report, results)
    for r in results:
        _say(
            out,
            lock,
            f"{r.vehicle}: {r.status.upper()} - {r.reason} (sim {r.sim_s:.1f} s, {r.decisions} decisions)",
        )
    _say(out, lock, f"fleet: {report / 'fleet.md'}")
    return code, results


def _watch(fleet: list[_Vehicle], shore: Launcher, o: FleetOptions) -> int:
    t0 = time.monotonic()
    open_ = list(fleet)
    while open_:
        now = time.monotonic()
        open_ = [v for v in open_ if not v.step(now)]
        shore.supervise_once()
        if now - t0 > o.wall_limit_s:
            for v in open_:
                v._end("failure", f"wall-clock limit of {o.wall_limit_s:.0f} s reached", v.result.sim_s, now)
            break
        if open_ and open_[0].bus is not None:
            open_[0].bus.wait_activity(0.05)
    return EXIT_OK if all(v.result.status == "success" for v in fleet) else EXIT_FAILURE


def _write_targets(path: str, launchers: Sequence[Launcher]) -> None:
    """One Prometheus file_sd for the whole fleet: every service with its `vehicle` target label."""
    if not path:
        return
    targets = [
        {
            "targets": [f"127.0.0.1:{c.metrics_port}"],
            "labels": {"service": c.name, "vehicle": la.opts.vehicle_id},
        }
        for la in launchers
        for c in la.children.values()
        if c.metrics_port
    ]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(targets, indent=2))


def _summary(report: Path, results: list[VehicleResult]) -> None:
    (report / "fleet.json").write_text(json.dumps([dataclasses.asdict(r) for r in results], indent=2) + "\n")
    lines = [
        "# Fleet",
        "",
        "| vehicle | scenario | seed | outcome | reason | sim (s) | decisions | plans received |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    lines += [
        f"| {r.vehicle} | {r.scenario} | {r.seed} | {r.status} | {r.reason} | {r.sim_s:.1f}"
        f" | {r.decisions} | {r.plans} |"
        for r in results
    ]
    (report / "fleet.md").write_text("\n".join(lines) + "\n")


def _say(out: IO[str], lock: threading.Lock, text: str) -> None:
    with lock:
        out.write(f"fleet | {text}\n")
        out.flush()


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla fleet", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=3, help="how many vehicles (ids auv0, auv1, ...)")
    p.add_argument(
        "--scenario", default="case_study", help="scenario of every vehicle, or one per vehicle (a,b,c)"
    )
    p.add_argument(
        "--seed", default="-1", help="seed of every vehicle, or one per vehicle (-1: the scenario's)"
    )
    p.add_argument(
        "--mission", default="", help="the mission of every vehicle (default: each scenario's own)"
    )
    p.add_argument(
        "--report",
        default="out/fleet",
        metavar="DIR",
        help="fleet.md, fleet.json, <vehicle>/ recordings (an earlier run's recordings there are replaced)",
    )
    p.add_argument("--stack", default=str(DEFAULT_STACK), help="stack file (its shore services start once)")
    p.add_argument("--realtime", action="store_true", help="real time instead of lockstep")
    p.add_argument(
        "--wall-limit", type=float, default=900.0, help="seconds before every open mission is ended"
    )
    p.add_argument("--no-report", action="store_true", help="keep the recordings, skip the HTML reports")
    p.add_argument(
        "--prometheus-targets", default="", help="write a Prometheus file_sd JSON of every service here"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="SVC.KEY=VALUE", help="config override (every vehicle)"
    )
    args = p.parse_args(argv)
    from services.cli import _overrides

    try:
        seeds = tuple(int(s) for s in args.seed.split(",") if s.strip())
        opts = FleetOptions(
            vehicles=args.vehicles,
            scenarios=tuple(s for s in args.scenario.split(",") if s),
            seeds=seeds,
            text=args.mission,
            report_dir=args.report,
            stack_file=args.stack,
            lockstep=not args.realtime,
            wall_limit_s=args.wall_limit,
            report=not args.no_report,
            prometheus_targets=args.prometheus_targets,
            extra=_overrides(args.set),
        )
    except ValueError as e:
        print(f"uvla fleet: {e}", file=sys.stderr)
        return EXIT_CONFIG
    code, _ = run_fleet(opts)
    return code
