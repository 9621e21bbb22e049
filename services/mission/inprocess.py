"""One episode with every service's logic composed in one process, for the benchmark's throughput.

The same service classes as the multi-process stack, built from the same config files and the
same mission overrides, exchange the same messages on an in-memory bus (`MemoryBus`, synchronous
delivery); the link emulator charges its delays in sim time and the embedded model is called
through httpx's WSGI transport, so client, prompts and parsing are the real ones. The poll order
is fixed, so the run is exactly repeatable. With the sonar (`MissionOptions.sonar`) the simulated
sonar answers every state right after the simulator steps, so it pings exactly where the
multi-process lockstep has it ping (there the simulator waits for it).

The work is the multi-process stack's: the camera renders on demand in lockstep in both (the
frames decisions use, services/camera), enhance computes its quality metrics at the same rate,
and with `record_dir` the recorder writes the same recording (its frames at the camera's
`record_frame_period_s`; without a recorder those frames are not rendered). A parity test
(tests/mission/test_parity.py) checks the outcome and trajectory against the multi-process Zenoh
run for the same scenario and seed.

`timings`, when given, receives the wall seconds spent in each component (its poll, less the bus
deliveries it triggered, which are counted under "bus") and in the loop itself ("loop").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import httpx

from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.camera.service import Camera, CameraConfig
from services.cerebellum.service import Cerebellum, CerebellumConfig
from services.enhance.service import EnhanceConfig, EnhanceService
from services.heuristic_vlm.app import App
from services.launcher.stack import REPO, check_timing
from services.link_emu.service import LinkEmu, LinkEmuConfig
from services.mission.benchmark import LOW_LIGHT_IRRADIANCE, EpisodeSpec
from services.mission.runner import MissionOptions, overrides
from services.mpc.service import MpcConfig, MpcService
from services.recorder.service import Recorder, RecorderConfig
from services.sim.service import SimConfig, SimService
from services.sonar.config import SonarConfig
from services.sonar.service import SonarService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock, WallClock
from shared.config import load
from shared.keys import Delivery
from shared.messages import Decision, Episode, Mission, MotionStatus, NavState
from shared.scenario import load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient

LOCAL = REPO / "deploy" / "local"
EMBEDDED_URL = "http://embedded.invalid/v1"


def _cfg(cls: type[Any], name: str, sets: list[str]) -> Any:
    return load(cls, name, file=LOCAL / f"{name}.toml", env={}, overrides=sets)


def options_for(spec: EpisodeSpec, sonar: bool = False) -> MissionOptions:
    sc = load_scenario(spec.scenario)
    profile, surfacing = spec.link_options
    return MissionOptions(
        text=sc.mission,
        scenario=spec.scenario,
        mode=spec.mode,
        controller=spec.controller,
        enhance=spec.enhance,
        turbidity_ntu=spec.ntu,
        seed=spec.seed,
        sonar=sonar,
        link=profile,
        surfacing=surfacing,
    )


def run_episode(spec: EpisodeSpec, max_wall_s: float = 600.0, *, sonar: bool = False) -> dict[str, Any]:
    """Run one episode to its verdict; returns the benchmark's CSV row fields. `sonar`: with the
    simulated sonar, its fan shown to the executor and the collision guard on."""
    opts = options_for(spec, sonar)
    sets = overrides(opts)
    if spec.low_light:
        sets["camera"].append(f"irradiance_scale={LOW_LIGHT_IRRADIANCE}")
    return run_composed(opts, sets, max_wall_s)


class TimedBus(MemoryBus):
    """A MemoryBus that adds the time of every delivery (encode excluded) to `bus_s`."""

    bus_s = 0.0

    def _put_raw(self, key: str, data: bytes, delivery: Delivery) -> None:
        t0 = time.perf_counter()
        try:
            super()._put_raw(key, data, delivery)
        finally:
            self.bus_s += time.perf_counter() - t0


R = TypeVar("R")


class Timers:
    """Wall seconds per component; what a call spent delivering on the bus goes to "bus"."""

    def __init__(self, bus: TimedBus, into: dict[str, float]) -> None:
        self.bus = bus
        self.s = into
        for name in (
            "sim",
            "sonar",
            "mpc",
            "camera",
            "enhance",
            "cerebellum",
            "link_emu",
            "brain_gateway",
            "recorder",
            "bus",
            "loop",
        ):
            self.s.setdefault(name, 0.0)

    def call(self, name: str, fn: Callable[[], R]) -> R:
        b0, t0 = self.bus.bus_s, time.perf_counter()
        try:
            return fn()
        finally:
            dt, db = time.perf_counter() - t0, self.bus.bus_s - b0
            self.s[name] += dt - db
            self.s["bus"] += db


def run_composed(
    opts: MissionOptions,
    sets: dict[str, list[str]],
    max_wall_s: float = 600.0,
    trajectory: list[NavState] | None = None,
    record_dir: str = "",
    timings: dict[str, float] | None = None,
    executor: Callable[[MemoryBus], Any] | None = None,
) -> dict[str, Any]:
    """`executor(bus)`, when given, replaces the cerebellum's model client (the benchmark's oracles)."""
    bus = TimedBus()
    clock = SimClock()
    bus.on_message(keys.SIM_CLOCK, lambda m: clock.update(m.stamp_ns))
    if trajectory is not None:
        bus.on_message(keys.NAV_STATE, trajectory.append)
    sim_cfg = _cfg(SimConfig, "sim", [*sets["sim"], "wait_for_camera=false", "wait_for_sonar=false"])
    # The recorder's frames only when there is a recorder (the multi-process stack always has one).
    cam_cfg = _cfg(
        CameraConfig, "camera", [*sets["camera"], *([] if record_dir else ["record_frame_period_s=0"])]
    )
    mpc_cfg = _cfg(MpcConfig, "mpc", sets["mpc"])
    link_cfg = _cfg(LinkEmuConfig, "link_emu", sets["link_emu"])
    gw_cfg = _cfg(
        BrainGatewayConfig, "brain_gateway", [*sets["brain_gateway"], f'vlm.base_url="{EMBEDDED_URL}"']
    )
    cb_cfg = _cfg(CerebellumConfig, "cerebellum", [*sets["cerebellum"], f'vlm.base_url="{EMBEDDED_URL}"'])
    check_timing(
        {"sim": sim_cfg, "camera": cam_cfg, "mpc": mpc_cfg, "link_emu": link_cfg, "cerebellum": cb_cfg}
    )
    sim = SimService(sim_cfg, bus, WallClock())
    camera = Camera(cam_cfg, bus, clock)
    enhance = EnhanceService(_cfg(EnhanceConfig, "enhance", sets["enhance"]), bus, clock)
    mpc = MpcService(mpc_cfg, bus, clock)
    sonar = (
        SonarService(_cfg(SonarConfig, "sonar", sets.get("sonar", [])), bus, clock) if opts.sonar else None
    )
    link = LinkEmu(link_cfg, bus, clock, shore_bus=bus)
    recorder = None
    if record_dir:
        rec_sets = [*sets["recorder"], f'out_dir="{Path(record_dir).resolve()}"']
        recorder = Recorder(_cfg(RecorderConfig, "recorder", rec_sets), bus, clock)
    app = App()
    clients = []

    def client(cfg: Any) -> VlmClient:
        c = VlmClient(cfg, transport=httpx.WSGITransport(app=app), env={})
        clients.append(c)
        return c

    gateway = BrainGateway(gw_cfg, bus, clock, planner=Planner(client(gw_cfg.vlm)))
    brain = executor(bus) if executor is not None else Executor(client(cb_cfg.vlm), mode=cb_cfg.mode)
    cerebellum = Cerebellum(cb_cfg, bus, clock, executor=brain)
    episodes = bus.subscribe(keys.SIM_EPISODE)
    decisions: list[Decision] = []
    bus.on_message(keys.DECISION, decisions.append)
    energy: dict[int, float] = {}
    bus.on_message(keys.MOTION_STATUS, lambda s: _energy(energy, s))
    # What the link delivered, on either side (bytes as they crossed).
    delivered = [bus.subscribe_raw(bus.key(r.dst)) for r in keys.LINK_ROUTES]
    link_bytes = 0
    tm = Timers(bus, timings if timings is not None else {})
    t0 = time.perf_counter()
    verdict: Episode | None = None
    mission_sent = False
    link.poll()  # its state first: the cerebellum picks the form of what it sends by it
    try:
        while verdict is None:
            tm.call("sim", sim.poll)
            if sonar is not None:
                tm.call("sonar", sonar.poll)
            if not mission_sent:
                bus.publish(keys.MISSION, Mission(mission_id=1, text=opts.text))
                mission_sent = True
            tm.call("mpc", mpc.poll)
            tm.call("camera", camera.poll)
            tm.call("enhance", enhance.poll)
            tm.call("cerebellum", cerebellum.poll)
            tm.call("link_emu", link.poll)
            tm.call("brain_gateway", gateway.poll)
            if recorder is not None:
                tm.call("recorder", recorder.step)
            for inbox in delivered:
                while (item := inbox.take()) is not None:
                    link_bytes += len(item[1])
            for ep in episodes.drain():
                if ep.status != "running":
                    verdict = ep
            if time.perf_counter() - t0 > max_wall_s:
                verdict = Episode(
                    scenario=opts.scenario, status="failure", reason="wall-clock limit (in process)"
                )
    finally:
        for c in clients:
            c.close()
        sim.close()
        if recorder is not None:
            tm.call("recorder", recorder.close)
        wall = time.perf_counter() - t0
        tm.s["loop"] += max(0.0, wall - sum(v for k, v in tm.s.items() if k != "loop"))
    return {
        "outcome": verdict.status,
        "reason": verdict.reason,
        "steps": len(decisions),
        "sim_s": round(verdict.elapsed_s, 3),
        "collisions": verdict.collisions,
        "path_m": round(verdict.path_length_m, 3),
        "energy_j": round(sum(energy.values()), 2),
        "model_calls": len(decisions) + gateway.answered,
        "link_bytes": link_bytes,
        "fallbacks": sum(1 for d in decisions if d.fallback),
        "guard_interventions": sum(1 for d in decisions if d.guard_reason),
        "sonar_pings": sonar.pings if sonar is not None else 0,
        "frames_rendered": camera.rendered,
        "frames_enhanced": enhance.published,
        "metrics_computed": enhance.enhancer.metrics_computed,
    }


def _energy(energy: dict[int, float], s: MotionStatus) -> None:
    if s.cmd_id >= 0:
        energy[s.cmd_id] = max(energy.get(s.cmd_id, 0.0), s.energy_j)


def main() -> None:  # python -m services.mission.inprocess: one case-study episode, timed
    spec = EpisodeSpec("case_study", 0.5, seed=0)
    t0 = time.perf_counter()
    row = run_episode(spec)
    print(row, f"wall {time.perf_counter() - t0:.2f} s", Path.cwd())


if __name__ == "__main__":
    main()
