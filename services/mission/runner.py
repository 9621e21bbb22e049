"""`uvla mission`: start the whole stack locally, run one mission to its end, stop, report.

The runner is a bus participant like any other: it publishes the mission on `mission`, watches
`sim/episode`, `mission/status`, `decision`, `link/state` and `nav/state` for the progress view, and
ends when the simulator judges the episode, at once when the cerebellum declares the mission
failed (its reason is the outcome's), or when the wall-clock limit passes. Exit codes: 0 success, 1 mission
failure, 2 an error (the stack did not start, a bad option).
"""

from __future__ import annotations

import dataclasses
import math
import socket
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO

import httpx

from services.launcher.stack import DEFAULT_STACK, Stack, check_stack, load_stack
from services.launcher.supervisor import Launcher, LaunchOptions, free_port
from shared import keys
from shared.bus import Bus, ZenohBus
from shared.config import BusConfig
from shared.lockstep import PARTICIPANTS
from shared.messages import ClockHold, Decision, Episode, LinkState, Mission, MissionStatus, NavState, Plan
from shared.plan_text import plan_from_compact
from shared.runtime import EXIT_CONFIG, EXIT_FAILURE, EXIT_OK
from shared.scenario import Scenario, load_scenario
from shared.text import MISSION_MAX_CHARS, one_line, printable

MISSION_ID = 1  # the runner's one mission; re-sent with the same id to a restarted cerebellum
# The services between a frame and a decision (and the plan in its window): their scheduling priority
# (`[<svc>.scheduling]`, shared/sched.py) is raised in real time only.
DECISION_PATH = ("camera", "enhance", "cerebellum", "heuristic_vlm", "brain_gateway")


@dataclasses.dataclass(kw_only=True)
class MissionOptions:
    text: str
    scenario: str = "case_study"
    mode: str = "dbm"  # dbm | sbm
    controller: str = "mpc"  # mpc | pid
    enhance: bool = True
    turbidity_ntu: float = -1.0  # -1: the scenario's
    link: str = ""  # underwater link profile; "" = the stack's default
    surfacing: str = ""  # the link emulator's surfacing ("never": only the underwater link); "" = the stack's
    seed: int = -1
    lockstep: bool = True
    report_dir: str = "out/mission"
    local_url: str = ""
    local_model: str = ""
    cloud_url: str = ""
    cloud_model: str = ""
    think_latency_s: float = -1.0
    wall_limit_s: float = 600.0
    stack_file: str = str(DEFAULT_STACK)
    vehicle: str = "auv0"
    # The scanning sonar (services/sonar, simulated), its fan as the executor's second image and the
    # collision guard; off: the stack runs without the sonar service.
    sonar: bool = False
    # The scenario's tank walls as the collision guard's geofence (an operator gives the operating
    # area with the mission); off: the vehicle may drive into them.
    fence: bool = True
    extra: dict[str, list[str]] = dataclasses.field(default_factory=dict)

    def validate(self) -> None:
        if not self.text.strip():
            raise ValueError("the mission text is empty")
        if len(self.text.encode()) > 8192:
            raise ValueError(f"the mission text is {len(self.text.encode())} bytes; at most 8192")
        if self.mode not in ("dbm", "sbm"):
            raise ValueError(f"--mode must be dbm or sbm, not {self.mode!r}")
        if self.controller not in ("mpc", "pid"):
            raise ValueError(f"--controller must be mpc or pid, not {self.controller!r}")
        if not (self.turbidity_ntu == -1.0 or 0 <= self.turbidity_ntu <= 1000):
            raise ValueError("--turbidity must be in [0, 1000] NTU")


def _q(v: str) -> str:
    return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'


def fence_override(scenario: Scenario) -> str:
    """`guard.fence_ned_m` for the scenario's tank (none in open water)."""
    t = scenario.tank
    bounds = [] if t.open_water else [t.x_min_m, t.x_max_m, t.y_min_m, t.y_max_m]
    return f"guard.fence_ned_m=[{', '.join(f'{v:g}' for v in bounds)}]"


def overrides(o: MissionOptions) -> dict[str, list[str]]:
    """Per-service `--set` overrides that realise the mission's options."""
    mode = "lockstep" if o.lockstep else "realtime"
    clock = "sim"
    out: dict[str, list[str]] = {
        "sim": [f"scenario={_q(o.scenario)}", f"mode={_q(mode)}", f"seed={o.seed}"],
        "camera": [
            f"scenario={_q(o.scenario)}",
            f"turbidity_ntu={o.turbidity_ntu}",
            f"seed={o.seed}",
            f"clock={_q(clock)}",
        ],
        "mpc": [f"control.controller={_q(o.controller)}", f"clock={_q(clock)}"],
        "enhance": [] if o.enhance else ["stages=[]"],
        "cerebellum": [
            f"rules.mode={_q(o.mode)}",
            f"lockstep={'true' if o.lockstep else 'false'}",
            f"clock={_q(clock)}",
        ],
        "link_emu": [f"scenario={_q(o.scenario)}", f"clock={_q(clock)}"],
        "brain_gateway": [],
        "recorder": [f"out_dir={_q(str(Path(o.report_dir).resolve()))}", 'name="mission"'],
        "sonar": [],
    }
    if o.sonar:
        # Lockstep: the simulator waits for each ping, the cerebellum for the fan and the guard's pings.
        out["sim"].append(f"wait_for_sonar={'true' if o.lockstep else 'false'}")
        out["sonar"] += [
            f"scenario={_q(o.scenario)}",
            f"turbidity_ntu={o.turbidity_ntu}",
            f"seed={o.seed}",
            f"clock={_q(clock)}",
        ]
        out["cerebellum"] += ['sonar_image="on"', 'guard.enabled="on"']
    else:
        out["sim"].append("wait_for_sonar=false")
        out["cerebellum"] += ['sonar_image="off"', 'guard.enabled="off"']
    if o.fence:
        out["cerebellum"].append(fence_override(load_scenario(o.scenario)))
    if o.lockstep:
        # Lockstep's outcome does not depend on wall speed: the decision path keeps the machine's
        # normal priority (the control loop, sim and MPC, decides for itself by the mode).
        for svc in DECISION_PATH:
            out.setdefault(svc, []).append("scheduling.raise_priority=false")
    if o.link:
        out["link_emu"].append(f"underwater_profile={_q(o.link)}")
    if o.surfacing:
        out["link_emu"].append(f"surfacing={_q(o.surfacing)}")
    if o.local_url:
        out["cerebellum"].append(f"vlm.base_url={_q(o.local_url)}")
    if o.local_model:
        out["cerebellum"].append(f"vlm.model={_q(o.local_model)}")
    if o.cloud_url:
        out["brain_gateway"].append(f"vlm.base_url={_q(o.cloud_url)}")
    if o.cloud_model:
        out["brain_gateway"].append(f"vlm.model={_q(o.cloud_model)}")
    if o.think_latency_s >= 0:
        out["cerebellum"].append(f"think_latency_s={o.think_latency_s}")
    for svc, items in o.extra.items():
        out.setdefault(svc, []).extend(items)
    return out


@dataclasses.dataclass
class MissionResult:
    code: int
    status: str
    reason: str
    wall_s: float
    sim_s: float = 0.0
    decisions: int = 0
    run_wall_s: float = 0.0  # from the mission's hand-out to the verdict (no stack start or stop)
    run_cpu_s: dict[str, float] = dataclasses.field(
        default_factory=dict
    )  # CPU per process over the same span
    report: Path | None = None
    recording: Path | None = None


class Progress:
    """What a person watching the mission sees: one line per decision and per link change; on a
    terminal also a live status line (sim time, sub-task, distance to goal)."""

    def __init__(self, out: IO[str], scenario: Scenario) -> None:
        self.out = out
        self.tty = out.isatty()
        self.scenario = scenario
        self.status = ""
        self.last_link: tuple[str, bool] | None = None
        self.started = False  # the mission has been handed out

    def line(self, text: str) -> None:
        text = printable(text)  # model and operator text never reaches the terminal with its control bytes
        if self.tty:
            self.out.write("\r\x1b[2K")
        self.out.write(text + "\n")
        if self.tty and self.status:
            self.out.write(self.status)
        self.out.flush()

    def decision(self, d: Decision) -> None:
        flags = " [sub-task done]" if d.sub_task_done else ""
        flags += " [MISSION DONE]" if d.mission_done else ""
        flags += f" [fallback: {d.fallback_reason}]" if d.fallback else ""
        self.line(
            f"step {d.step:3d} | task {d.sub_task_index}: {d.sub_task[:60]} | {d.decision} {d.velocity}{flags}"
        )
        self.line(f"         | {d.reasoning[:200]}")

    def plan(self, p: Plan) -> None:
        if not p.ok:
            self.line(f"plan refused: {p.refusal}")
            return
        self.line(f"plan from {p.model or 'cloud brain'} ({len(p.sub_tasks)} sub-tasks):")
        for i, s in enumerate(p.sub_tasks):
            self.line(f"  {i}. {s.instruction}")

    def link(self, s: LinkState) -> None:
        if (s.profile, s.surfaced) != self.last_link:
            self.last_link = (s.profile, s.surfaced)
            self.line(f"link: {s.profile} ({'surfaced' if s.surfaced else 'submerged'})")

    def tick(self, nav: NavState | None, ep: Episode | None) -> None:
        if not self.tty or nav is None:
            return
        x, y, _ = nav.position_ned_m
        dist = self.scenario.goal_distance_m(x, y, nav.position_ned_m[2])
        self.status = (
            f"t={nav.stamp_ns / 1e9:6.1f} s  pos=({x:5.2f},{y:5.2f})  yaw={math.degrees(nav.euler_rad[2]):6.1f} deg"
            + (f"  goal {dist:5.2f} m" if dist is not None else "")
            + (f"  collisions {ep.collisions}" if ep else "")
        )
        self.out.write("\r\x1b[2K" + self.status)
        self.out.flush()


@dataclasses.dataclass
class Watch:
    """What the runner has seen so far; handed to an `on_tick` hook (the fault injector uses it)."""

    launcher: Launcher
    bus: Bus
    decisions: list[Decision] = dataclasses.field(default_factory=list)
    episode: Episode | None = None
    nav: NavState | None = None
    handed_out: float = 0.0  # monotonic time the mission was published
    cpu_at_hand_out: dict[str, float] = dataclasses.field(
        default_factory=dict
    )  # each process's CPU seconds then


Hook = Callable[[Watch], None]


PROBE_TIMEOUT_S = 5.0


def probe_models(base_url: str, model: str = "", timeout_s: float = PROBE_TIMEOUT_S) -> tuple[str, str]:
    """GET <base_url>/models, as OpenAI-compatible servers answer it: ("", note) when the endpoint
    answers (a 401/403 too: it is there, the key is the brain's business), (error, "") when it
    cannot be reached or fails. The note says when `model` is not among those it lists."""
    url = base_url.rstrip("/") + "/models"
    try:
        r = httpx.get(url, timeout=httpx.Timeout(timeout_s, connect=min(timeout_s, 3.0)))
    except httpx.TimeoutException:
        return f"{base_url} is unreachable: GET {url} timed out after {timeout_s:.0f} s", ""
    except httpx.HTTPError as e:
        return f"{base_url} is unreachable: GET {url} failed ({type(e).__name__}: {e})", ""
    if r.status_code >= 500:
        return f"{base_url} is failing: GET {url} answered HTTP {r.status_code}", ""
    if r.status_code != 200:
        return "", f"GET {url} answered HTTP {r.status_code}"
    try:
        ids = [m["id"] for m in r.json()["data"]]
    except (ValueError, KeyError, TypeError):
        return "", f"GET {url} did not list models"
    if model and model not in ids:
        return "", f"{base_url} does not list model {model!r} (it lists: {', '.join(map(str, ids[:8]))})"
    return "", ""


def probe_brains(o: MissionOptions) -> str:
    """The model endpoints given on the command line, probed before the stack starts; '' if all answer.
    (The embedded model server is started by the stack itself and needs no probe.)"""
    brains = [("executor", "--local-url", o.local_url, o.local_model)]
    if o.mode == "dbm":
        brains.append(("cloud brain", "--cloud-url", o.cloud_url, o.cloud_model))
    for role, flag, url, model in brains:
        if not url:
            continue
        error, note = probe_models(url, model)
        if error:
            return f"the {role} model endpoint {error} (check {flag})"
        if note:
            print(f"uvla mission: note: the {role} model endpoint: {note}", file=sys.stderr)
    return ""


def run_mission(
    o: MissionOptions, out: IO[str] = sys.stdout, stack: Stack | None = None, on_tick: Hook | None = None
) -> MissionResult:
    t_start = time.monotonic()
    try:
        o.validate()
        # One safe line: control and bidi characters removed, whitespace folded. Too long is an error, not a cut.
        clean = one_line(o.text, max_chars=len(o.text) + 1)
        if len(clean) > MISSION_MAX_CHARS:
            raise ValueError(f"the mission text is {len(clean)} characters; at most {MISSION_MAX_CHARS}")
        o = dataclasses.replace(o, text=clean)
        o.validate()  # it may be empty now
        scenario = load_scenario(o.scenario)
        stack = stack or load_stack(o.stack_file)
        if o.sonar and "sonar" not in stack.names():
            raise ValueError(
                "--sonar on needs a stack with the sonar service (deploy/local/stack.toml has one)"
            )
        if not o.sonar and "sonar" in stack.names():
            stack = stack.select(without=["sonar"])
        sets = overrides(o)
        check_stack(stack, sets)
    except ValueError as e:  # ScenarioError, StackError are ValueErrors
        print(f"uvla mission: {e}", file=sys.stderr)
        return MissionResult(EXIT_CONFIG, "error", str(e), 0.0)
    unreachable = probe_brains(o)
    if unreachable:  # before anything starts or is written: the mission could not get one decision
        print(f"uvla mission: {unreachable}", file=sys.stderr)
        return MissionResult(EXIT_CONFIG, "error", unreachable, time.monotonic() - t_start)
    report_dir = Path(o.report_dir)
    report_dir.mkdir(parents=True, exist_ok=True)
    prefix = "m" + uuid.uuid4().hex[:8]
    # The cerebellum keeps plan and progress here: a restarted one goes on with the mission.
    sets["cerebellum"].append(f"state_dir={_q(str((report_dir / 'cerebellum_state').resolve()))}")
    if "heuristic_vlm" in stack.names():
        # The embedded model server on a free port, so missions (and tests) can run side by side.
        port = free_port()
        url = f"http://127.0.0.1:{port}/v1"
        sets.setdefault("heuristic_vlm", []).append(f"port={port}")
        if not o.local_url:
            sets["cerebellum"].append(f"vlm.base_url={_q(url)}")
        if not o.cloud_url:
            sets["brain_gateway"].append(f"vlm.base_url={_q(url)}")
    if {"ardusub_emu", "mavlink_bridge"} <= set(stack.names()):
        # The MAVLink link on a free loopback UDP port, so missions (and tests) can run side by side.
        udp = free_udp_port()
        sets.setdefault("ardusub_emu", []).append(f'endpoint="udpout:127.0.0.1:{udp}"')
        sets.setdefault("mavlink_bridge", []).append(f'endpoint="udpin:127.0.0.1:{udp}"')
    log_file = open(report_dir / "services.log", "w", encoding="utf-8")  # noqa: SIM115 - closed below
    launcher = Launcher(
        stack,
        LaunchOptions(
            vehicle_id=o.vehicle,
            key_prefix=prefix,
            router_listen="tcp/127.0.0.1:0",
            overrides=sets,
            log_format="pretty",
        ),
        out=log_file,
    )
    progress = Progress(out, scenario)
    result = MissionResult(EXIT_FAILURE, "failure", "", 0.0)
    try:
        progress.line(f"starting the stack ({', '.join(stack.names())}); service logs: {log_file.name}")
        try:
            launcher.start()
        except RuntimeError as e:
            result = MissionResult(
                EXIT_CONFIG, "error", f"the stack did not start: {e}", time.monotonic() - t_start
            )
            return result
        progress.line(
            f"mission: {o.text!r} in scenario {scenario.name} ({'lockstep' if o.lockstep else 'real time'},"
            f" {o.mode}, {o.controller}, enhance {'on' if o.enhance else 'off'},"
            f" sonar {'on' if o.sonar else 'off'})"
        )
        cfg = BusConfig(connect=(launcher.endpoint,), vehicle_id=o.vehicle, key_prefix=prefix)
        with ZenohBus.open(cfg) as bus:
            launcher.on_event = _recovery(bus, o, progress)
            watch = Watch(launcher, bus)
            try:
                result = _watch(watch, o, progress, t_start, on_tick)
                result.run_wall_s = time.monotonic() - watch.handed_out
                cpu = {**launcher.cpu_seconds(), "runner": time.process_time()}
                before = watch.cpu_at_hand_out
                # (a process restarted since counts from its start)
                result.run_cpu_s = {
                    k: v - before[k] if before.get(k, v + 1) <= v else v for k, v in cpu.items()
                }
            finally:
                launcher.on_event = None
    finally:
        launcher.stop()
        log_file.close()
    recording = report_dir / "mission.mcap"
    if recording.exists():
        from services.mission.report import write_report

        result.recording = recording
        result.report = write_report(recording, report_dir, scenario=o.scenario, title=o.text)
    result.wall_s = time.monotonic() - t_start
    progress.line(
        f"outcome: {result.status.upper()} - {result.reason} (sim {result.sim_s:.1f} s, wall "
        f"{result.wall_s:.1f} s, {result.decisions} decisions)"
    )
    if result.report:
        progress.line(f"report: {result.report}")
    return result


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


THINKERS = PARTICIPANTS  # the participants that hold the sim clock (shared/lockstep.py)


def _declared_failure(statuses: list[MissionStatus]) -> MissionStatus | None:
    """The cerebellum's failure verdict on the runner's mission, if one is among `statuses`."""
    return next((s for s in statuses if s.mission_id == MISSION_ID and s.status == "failure"), None)


def _recovery(bus: Bus, o: MissionOptions, progress: Progress) -> Callable[[str, str], None]:
    """What the runner does when a service goes or comes back (liveliness, from the launcher).

    A participant that died cannot release the sim clock it held: release it on its behalf, when it
    goes and again when it is back (a hold placed in its name while it was down, the link
    emulator's with a delivery, was for a message the new process never got). A restarted
    cerebellum has lost its mission: give it the mission again (it plans anew).
    """
    hold = bus.publisher(keys.SIM_HOLD)
    mission = bus.publisher(keys.MISSION)
    restarted: set[str] = set()

    def on_event(event: str, service: str) -> None:
        # Process events ("exit", "restart"), not liveliness alone: a router restart hides every
        # token for a moment without any service having lost its state.
        if event == "exit" and service in THINKERS:
            hold.put(ClockHold(participant=service, hold=False, reason=f"{service} is gone"))
            progress.line(f"{service} is gone: its clock hold released; the launcher restarts it")
        elif event == "restart":
            restarted.add(service)
        elif event == "up" and service in restarted:
            restarted.discard(service)
            if service in THINKERS:
                hold.put(ClockHold(participant=service, hold=False, reason=f"{service} is back"))
            if service == "cerebellum" and progress.started:
                # The same mission (same id): a cerebellum that resumed it from its state file goes on.
                mission.put(Mission(mission_id=MISSION_ID, text=o.text))
                progress.line("cerebellum is back: mission sent again")

    return on_event


def _watch(
    w: Watch, o: MissionOptions, progress: Progress, t_start: float, on_tick: Hook | None
) -> MissionResult:
    bus = w.bus
    episodes = bus.subscribe(keys.SIM_EPISODE)
    decisions = bus.subscribe(keys.DECISION)
    plans = bus.subscribe(keys.DOWNLINK_PLAN)
    compact_plans = bus.subscribe(keys.DOWNLINK_PLAN_COMPACT)
    links = bus.subscribe(keys.LINK_STATE)
    nav = bus.subscribe(keys.NAV_STATE, wake=False)  # shown in the progress line only: no 50 Hz wake-ups
    statuses = bus.subscribe(keys.MISSION_STATUS)
    mission = bus.publisher(keys.MISSION)
    time.sleep(0.2)
    w.cpu_at_hand_out = {**w.launcher.cpu_seconds(), "runner": time.process_time()}
    mission.put(Mission(mission_id=MISSION_ID, text=o.text))
    w.handed_out = time.monotonic()
    progress.started = True
    done_at: float | None = None
    last_tick = 0.0
    while True:
        now = time.monotonic()
        for ep in episodes.drain():
            w.episode = ep
            if ep.status != "running":
                return MissionResult(
                    EXIT_OK if ep.status == "success" else EXIT_FAILURE,
                    ep.status,
                    ep.reason,
                    now - t_start,
                    ep.elapsed_s,
                    len(w.decisions),
                )
        for d in decisions.drain():
            w.decisions.append(d)
            progress.decision(d)
            if d.mission_done and done_at is None:
                done_at = now
        ended = _declared_failure(statuses.drain())
        if ended is not None:
            # The vehicle gave the mission up (a brain unreachable, a refused mission, a budget spent):
            # nothing more will happen, so the outcome is its reason, now, not the simulator's time limit.
            progress.line(f"the cerebellum ended the mission: {ended.reason}")
            sim_s = w.episode.elapsed_s if w.episode else (w.nav.stamp_ns / 1e9 if w.nav else 0.0)
            return MissionResult(
                EXIT_FAILURE,
                "failure",
                ended.reason or "the cerebellum ended the mission",
                now - t_start,
                sim_s,
                len(w.decisions),
            )
        for p in plans.drain():
            progress.plan(p)
        for c in compact_plans.drain():
            progress.plan(
                dataclasses.replace(plan_from_compact(c, o.text), model="typed plan over the narrow link")
            )
        link = links.take()
        if link is not None:
            progress.link(link)
        w.nav = nav.last() or w.nav
        w.launcher.supervise_once()  # restart a service that died (with backoff), as `uvla up` does
        if now - last_tick > 0.25:
            progress.tick(w.nav, w.episode)
            last_tick = now
        if on_tick is not None:
            on_tick(w)
        sim_s = w.episode.elapsed_s if w.episode else 0.0
        n_decisions = len(w.decisions)
        if done_at is not None and now - done_at > 5.0:
            return MissionResult(
                EXIT_FAILURE,
                "failure",
                "the vehicle declared the mission done, but the success criterion is not met",
                now - t_start,
                sim_s,
                n_decisions,
            )
        if now - t_start > o.wall_limit_s:
            return MissionResult(
                EXIT_FAILURE,
                "failure",
                f"wall-clock limit of {o.wall_limit_s:.0f} s reached",
                now - t_start,
                sim_s,
                n_decisions,
            )
        bus.wait_activity(0.05)
