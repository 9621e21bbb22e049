"""Sonar figures: the simulated ping's cost, a sector scan's length in sim time, the round trip to
the emulated Ping360 through brping, the collision guard against a "forward high" model, and
success on the library scenarios in murky water with the sonar on and off.

- `sonar_ping_ms_{200,1200}`: wall ms to simulate one ping (physics, speckle, 8-bit samples) at 200
  and 1200 samples, 10 m, in the case study (median of 300 pings, one core).
- `sonar_sector_scan_sim_s`: sim seconds for one pass over the default 180 deg sector (2 gradians a
  ping, 10 m), as the simulated source really schedules it (first to last ping); `_full_turn_` the
  same for 360 deg.
- `sonar_emulator_round_trip_ms`: a ping through brping (transducer -> device_data over UDP on
  loopback) with ping360_emu answering, median; `_overhead_ms` is that less the ping's own 25.4 ms.
- `guard_collisions_{on,off}`, `guard_interventions_forward_high`: the in-process stack (simulator,
  sonar, MPC, cerebellum) with a model that always says "forward high", a wall 4 m ahead, 30 sim s.
- `success_rate_<family>_<ntu>ntu_dbm_sonar` (and `_nosonar`, the same episodes without the sonar):
  the procedural layouts of the pillar ("object"), buoy and avoid families
  (services/mission/evaluation/generators.py, seeds SEED0..) at 10 and 18 NTU, `EPISODES` layouts a
  cell in `make bench` (its time budget); `collisions_<ntu>ntu_dbm_{sonar,nosonar}` their sum. The
  seeds start at 2000: the sonar-led search was tuned on 1000-1009, and these were not looked at.
  A longer run: `python -m bench.bench_sonar --episodes 10` (each cell printed with its Wilson 95 %
  interval).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing as mp
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bench.common import median, record
from services.mission.benchmark import LOW_LIGHT_IRRADIANCE, EpisodeSpec, episode_inputs, wilson
from services.mission.inprocess import run_composed
from services.mission.runner import MissionOptions, overrides
from services.ping360_emu.service import Ping360EmuConfig, Ping360EmuService
from services.sonar.config import SonarConfig
from services.sonar.scan import Scan, SimulatedSonar
from services.sonar.service import SonarService
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import ModelDecision, NavState
from shared.ping360 import PingSettings, ScanPattern, SonarMount, ping_duration_s
from shared.scenario import load_scenario
from shared.sonar_physics import SonarScene
from shared.vlm.client import ChatResult

TASKS = ("object", "buoy", "avoid")
NTUS = (10.0, 18.0)
EPISODES = 4
SEED0 = 2000


def ping_cost_ms(samples: int) -> float:
    scene = SonarScene(load_scenario("case_study"))
    s = PingSettings.for_range(10.0, number_of_samples=samples)
    times = []
    for i in range(300):
        t0 = time.perf_counter()
        scene.ping((0.0, 0.0, 1.5), (0.0, 0.0, 0.0), math.radians(-90 + 0.6 * i), s, seed=0, index=i)
        times.append((time.perf_counter() - t0) * 1000.0)
    return median(times)


def scan_sim_s(full_turn: bool) -> float:
    pattern = ScanPattern(start_grad=0, stop_grad=0, mode="wrap") if full_turn else ScanPattern()
    scan = Scan(PingSettings.for_range(10.0), pattern, SonarMount(), 1500.0)
    sim = SimulatedSonar(SonarScene(load_scenario("case_study")), scan, seed=0)
    pings = []
    k = 0
    while len(pings) <= pattern.sweep_pings():
        nav = NavState(
            stamp_ns=k * 20_000_000,
            seq=k,
            position_ned_m=(0.0, 0.0, 1.5),
            euler_rad=(0.0, 0.0, 0.0),
            velocity_body_mps=(0.0, 0.0, 0.0),
            angular_velocity_body_radps=(0.0, 0.0, 0.0),
            depth_m=1.5,
        )
        pings += sim.on_state(nav)
        k += 1
    return (pings[pattern.sweep_pings()].stamp_ns - pings[0].stamp_ns) / 1e9


def emulator_round_trip_ms() -> tuple[float, float]:
    bus = MemoryBus()
    emu = Ping360EmuService(Ping360EmuConfig(port=0), bus, WallClock())
    stop = threading.Event()
    t = threading.Thread(target=emu.run, args=(stop,), daemon=True)
    t.start()
    svc = SonarService(SonarConfig(source=f"udp:127.0.0.1:{emu.port}"), bus, WallClock())
    try:
        assert svc._open(stop)
        times = []
        for _ in range(120):
            t0 = time.perf_counter()
            if svc.device_step() is not None:
                times.append((time.perf_counter() - t0) * 1000.0)
    finally:
        svc.close()
        stop.set()
        t.join(5)
        emu.close()
    rt = median(times)
    return rt, rt - ping_duration_s(svc.scan.settings, 2) * 1000.0


WALL = """
name = "wall_ahead"
mission = "Go forward."
[tank]
x_min_m = -2.0
x_max_m = 12.0
y_min_m = -4.0
y_max_m = 4.0
[[objects]]
id = "wall"
kind = "wall"
position_m = [4.0, -4.0]
end_m = [4.0, 4.0]
[success]
kind = "reach"
time_limit_s = 30.0
"""


class ForwardHigh:
    def decide(self, *args: Any, **kw: Any) -> tuple[ModelDecision, ChatResult]:
        return (
            ModelDecision(reasoning="full ahead", decision="forward", velocity="high"),
            ChatResult(
                content="",
                reasoning="",
                latency_s=0.0,
                prompt_tokens=0,
                completion_tokens=0,
                retries=0,
                model="forward-high",
            ),
        )


def guard_runs(tmp: Path) -> dict[str, dict[str, Any]]:
    path = tmp / "wall_ahead.toml"
    path.write_text(WALL)
    opts = MissionOptions(text="Go forward.", scenario=str(path), mode="sbm", sonar=True)
    out = {"on": run_composed(opts, overrides(opts), executor=lambda bus: ForwardHigh())}
    sets = overrides(opts)
    sets["cerebellum"].append('guard.enabled="off"')
    out["off"] = run_composed(opts, sets, executor=lambda bus: ForwardHigh())
    return out


def _episode(args: tuple[str, float, int, bool]) -> dict[str, Any]:
    task, ntu, seed, sonar = args
    spec = EpisodeSpec(task, ntu, seed=seed, layout="generated")
    with tempfile.TemporaryDirectory(prefix="uvla-bench-sonar-layout-") as d:
        opts, _, _ = episode_inputs(spec, Path(d))  # the generated layout, written for the episode
        opts = dataclasses.replace(opts, sonar=sonar)
        sets = overrides(opts)
        if spec.low_light:
            sets["camera"].append(f"irradiance_scale={LOW_LIGHT_IRRADIANCE}")
        row = run_composed(opts, sets)
    return {**row, "task": task, "ntu": ntu, "seed": seed, "sonar": sonar}


def success_rows(
    episodes: int = EPISODES, seed0: int = SEED0, ntus: Sequence[float] = NTUS, workers: int = 2
) -> list[dict[str, Any]]:
    jobs = [(t, n, seed0 + i, s) for t in TASKS for n in ntus for i in range(episodes) for s in (True, False)]
    with mp.get_context("spawn").Pool(workers) as pool:
        return list(pool.imap_unordered(_episode, jobs))


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m bench.bench_sonar", description=(__doc__ or "").split("\n\n")[0]
    )
    ap.add_argument("--episodes", type=int, default=EPISODES, help="layouts per (family, NTU, sonar on/off)")
    ap.add_argument("--seed0", type=int, default=SEED0, help="first layout seed")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(list(argv or []))  # bench.run calls main() with its own argv left alone
    figures: dict[str, tuple[float, str]] = {
        "sonar_ping_ms_200": (ping_cost_ms(200), "ms"),
        "sonar_ping_ms_1200": (ping_cost_ms(1200), "ms"),
        "sonar_sector_scan_sim_s": (scan_sim_s(False), "s"),
        "sonar_full_turn_scan_sim_s": (scan_sim_s(True), "s"),
    }
    rt, overhead = emulator_round_trip_ms()
    figures["sonar_emulator_round_trip_ms"] = (rt, "ms")
    figures["sonar_emulator_overhead_ms"] = (overhead, "ms")
    with tempfile.TemporaryDirectory(prefix="uvla-bench-sonar-") as tmp:
        g = guard_runs(Path(tmp))
    figures["guard_collisions_on"] = (float(g["on"]["collisions"]), "collisions")
    figures["guard_collisions_off"] = (float(g["off"]["collisions"]), "collisions")
    figures["guard_interventions_forward_high"] = (float(g["on"]["guard_interventions"]), "holds")
    rows = success_rows(args.episodes, args.seed0, NTUS, args.workers)
    for sonar in (True, False):
        tag = "sonar" if sonar else "nosonar"
        for ntu in NTUS:
            cell = [r for r in rows if r["sonar"] == sonar and r["ntu"] == ntu]
            figures[f"collisions_{ntu:g}ntu_dbm_{tag}"] = (
                float(sum(r["collisions"] for r in cell)),
                "collisions",
            )
            for task in TASKS:
                got = [r["outcome"] == "success" for r in cell if r["task"] == task]
                figures[f"success_rate_{task}_{ntu:g}ntu_dbm_{tag}"] = (statistics.mean(got), "ratio")
                lo, hi = wilson(sum(got), len(got))
                coll = sum(r["collisions"] for r in cell if r["task"] == task)
                print(
                    f"  {task:8s} {ntu:4g} NTU sonar {'on ' if sonar else 'off'}: {sum(got)}/{len(got)} "
                    f"[{100 * lo:.0f}, {100 * hi:.0f}] %, {coll} collisions"
                )
    for r in sorted(rows, key=lambda r: (r["task"], r["ntu"], not r["sonar"])):
        print(
            f"  {r['task']:10s} {r['ntu']:4g} NTU sonar {'on ' if r['sonar'] else 'off'} {r['outcome']:8s} "
            f"{r['collisions']} coll, {r['guard_interventions']} held, {r['steps']} steps: {r['reason'][:70]}"
        )
    record(figures)


if __name__ == "__main__":
    main(sys.argv[1:])
