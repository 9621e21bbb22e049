"""One episode with every service's logic composed in one process, for the benchmark's throughput.

The same service classes as the multi-process stack, built from the same config files and the
same mission overrides, exchange the same messages on an in-memory bus (`MemoryBus`, synchronous
delivery); the link emulator charges its delays in sim time and the embedded model is called
through httpx's WSGI transport, so client, prompts and parsing are the real ones. Two
differences, both invisible to the trajectory: the poll order is fixed (so the run is exactly
repeatable), and the camera renders only the frames the cerebellum asks for (a frame is a pure
function of the pose and the step; rendering the unused 90 % would only cost time).
A parity test (tests/mission/test_parity.py) checks the outcome and trajectory against the
multi-process Zenoh run for the same scenario and seed.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.camera.service import Camera, CameraConfig
from services.cerebellum.service import Cerebellum, CerebellumConfig, Phase
from services.enhance.service import EnhanceConfig, EnhanceService
from services.heuristic_vlm.app import App
from services.launcher.stack import REPO, check_timing
from services.link_emu.service import LinkEmu, LinkEmuConfig
from services.mission.benchmark import LOW_LIGHT_IRRADIANCE, EpisodeSpec
from services.mission.runner import MissionOptions, overrides
from services.mpc.service import MpcConfig, MpcService
from services.sim.service import SimConfig, SimService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock, WallClock
from shared.config import load
from shared.messages import Decision, Episode, Mission, MotionStatus, NavState
from shared.scenario import load_scenario
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient

LOCAL = REPO / "deploy" / "local"
EMBEDDED_URL = "http://embedded.invalid/v1"


def _cfg(cls: type[Any], name: str, sets: list[str]) -> Any:
    return load(cls, name, file=LOCAL / f"{name}.toml", env={}, overrides=sets)


def options_for(spec: EpisodeSpec) -> MissionOptions:
    sc = load_scenario(spec.scenario)
    profile, surfacing = spec.link_options
    return MissionOptions(text=sc.mission, scenario=spec.scenario, mode=spec.mode, controller=spec.controller,
                          enhance=spec.enhance, turbidity_ntu=spec.ntu, seed=spec.seed, link=profile,
                          surfacing=surfacing)  # fmt: skip


def run_episode(spec: EpisodeSpec, max_wall_s: float = 600.0) -> dict[str, Any]:
    """Run one episode to its verdict; returns the benchmark's CSV row fields."""
    opts = options_for(spec)
    sets = overrides(opts)
    if spec.low_light:
        sets["camera"].append(f"irradiance_scale={LOW_LIGHT_IRRADIANCE}")
    return run_composed(opts, sets, max_wall_s)


def run_composed(opts: MissionOptions, sets: dict[str, list[str]], max_wall_s: float = 600.0,
                 trajectory: list[NavState] | None = None,
                 executor: Callable[[MemoryBus], Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """`executor(bus)`, when given, replaces the cerebellum's model client (the benchmark's oracles)."""
    bus = MemoryBus()
    clock = SimClock()
    bus.on_message(keys.SIM_CLOCK, lambda m: clock.update(m.stamp_ns))
    states: deque[NavState] = deque(maxlen=64)
    bus.on_message(keys.NAV_STATE, states.append)
    if trajectory is not None:
        bus.on_message(keys.NAV_STATE, trajectory.append)
    # The sim does not wait for every camera step here: frames are rendered on demand (see above).
    sim_cfg = _cfg(SimConfig, "sim", [*sets["sim"], "wait_for_camera=false"])
    cam_cfg = _cfg(CameraConfig, "camera", sets["camera"])
    mpc_cfg = _cfg(MpcConfig, "mpc", sets["mpc"])
    link_cfg = _cfg(LinkEmuConfig, "link_emu", sets["link_emu"])
    gw_cfg = _cfg(BrainGatewayConfig, "brain_gateway", [*sets["brain_gateway"], f'vlm.base_url="{EMBEDDED_URL}"'])
    cb_cfg = _cfg(CerebellumConfig, "cerebellum", [*sets["cerebellum"], f'vlm.base_url="{EMBEDDED_URL}"'])
    check_timing({"sim": sim_cfg, "camera": cam_cfg, "mpc": mpc_cfg, "link_emu": link_cfg, "cerebellum": cb_cfg})
    sim = SimService(sim_cfg, bus, WallClock())
    camera = Camera(cam_cfg, bus, clock)
    # Image-quality metrics are for people watching, not for the decisions: skipped here (~10 % of the time).
    enhance = EnhanceService(_cfg(EnhanceConfig, "enhance", [*sets["enhance"], "quality_metrics=false"]), bus, clock)
    mpc = MpcService(mpc_cfg, bus, clock)
    link = LinkEmu(link_cfg, bus, clock, shore_bus=bus)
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
    decimation = cam_cfg.decimation
    t0 = time.perf_counter()
    verdict: Episode | None = None
    mission_sent = False
    link.poll()  # its state first: the cerebellum picks the form of what it sends by it
    try:
        while verdict is None:
            sim.poll()
            if not mission_sent:
                bus.publish(keys.MISSION, Mission(mission_id=1, text=opts.text))
                mission_sent = True
            mpc.poll()
            if cerebellum.phase in (Phase.FRAME_WAIT, Phase.PLAN_WAIT) or not camera.last_frame:
                _render_wanted(camera, states, decimation)
            enhance.poll()
            cerebellum.poll()
            link.poll()
            gateway.poll()
            for inbox in delivered:
                while (item := inbox.take()) is not None:
                    link_bytes += len(item[1])
            for ep in episodes.drain():
                if ep.status != "running":
                    verdict = ep
            if time.perf_counter() - t0 > max_wall_s:
                verdict = Episode(scenario=opts.scenario, status="failure", reason="wall-clock limit (in process)")
    finally:
        for c in clients:
            c.close()
        sim.close()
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
    }


def _energy(energy: dict[int, float], s: MotionStatus) -> None:
    if s.cmd_id >= 0:
        energy[s.cmd_id] = max(energy.get(s.cmd_id, 0.0), s.energy_j)


def _render_wanted(camera: Camera, states: deque[NavState], decimation: int) -> None:
    """Render the frame of the newest camera step we have a state for, once."""
    camera.states.drain()
    for nav in reversed(states):
        if nav.seq % decimation == 0:
            if camera.last_state_seq != nav.seq:
                camera.handle_state(nav)
            return


def main() -> None:  # python -m services.mission.inprocess: one case-study episode, timed
    spec = EpisodeSpec("case_study", 0.5, seed=0)
    t0 = time.perf_counter()
    row = run_episode(spec)
    print(row, f"wall {time.perf_counter() - t0:.2f} s", Path.cwd())


if __name__ == "__main__":
    main()
