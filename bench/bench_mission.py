"""Mission figures: the demo's wall time, wall seconds per sim minute for the in-process and the
Zenoh paths (same scenario and seed), the fixed library scenarios as regression cases, and a
smoke run of the success table on generated layouts.

The smoke run (bench/success_smoke/) is every task family x {0.5, 10} NTU x {DBM, perception
oracle, map oracle}, one layout a cell: it has to fit `make bench`'s budget (15 minutes on 2
cores in all). An episode costs about 0.12 CPU-s per sim second: median 3.1 CPU-s for one that
succeeds, 17.5-18.8 for one that runs to the 150 s time limit (measured over 205 validation
episodes, bench/success_validation/), so the smoke is about 700 CPU-s (6 minutes on 2 cores). The
short table, >= 10 layouts a cell over the whole matrix (1920 episodes, about 22,700 CPU-s from the
same medians: 3 hours on 2 cores), is its own target, `make bench-success` (bench/success_short/).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from bench.common import record
from services.mission.benchmark import (
    TASKS,
    EpisodeSpec,
    figures,
    load_rows,
    markdown,
    matrix,
    plot,
    run_matrix,
)
from services.mission.inprocess import run_episode
from services.mission.runner import MissionOptions, run_mission
from shared.scenario import load_scenario

HERE = Path(__file__).resolve().parent
SMOKE_EPISODES = 1
SMOKE_NTU = (0.5, 10.0)


def per_sim_minute(wall_s: float, sim_s: float) -> float:
    return wall_s / (sim_s / 60.0) if sim_s > 0 else float("nan")


def main() -> None:
    figs: dict[str, tuple[float, str]] = {}
    tmp = Path(tempfile.mkdtemp(prefix="uvla-bench-mission-"))
    try:
        sc = load_scenario("case_study")
        t0 = time.perf_counter()
        demo = run_mission(MissionOptions(text=sc.mission, report_dir=str(tmp / "demo")))
        figs["demo_wall_s"] = (time.perf_counter() - t0, "s")
        figs["demo_success"] = (1.0 if demo.status == "success" else 0.0, "bool")
        figs["episode_wall_s_per_sim_min_zenoh"] = (per_sim_minute(demo.wall_s, demo.sim_s), "s")
        # The same run without starting and stopping the ten processes: the steady-state figure.
        figs["episode_wall_s_per_sim_min_zenoh_running"] = (per_sim_minute(demo.run_wall_s, demo.sim_s), "s")
        spec = EpisodeSpec("case_study", sc.water.turbidity_ntu, seed=sc.seed)
        t0 = time.perf_counter()
        r = run_episode(spec)
        wall = time.perf_counter() - t0
        figs["episode_wall_s_per_sim_min_inprocess"] = (per_sim_minute(wall, float(r["sim_s"])), "s")
        figs["inprocess_vs_zenoh_speedup"] = (
            figs["episode_wall_s_per_sim_min_zenoh"][0] / figs["episode_wall_s_per_sim_min_inprocess"][0], "x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    # The fixed library scenarios: seed-pinned regression cases (DBM, clear water, the scenario's seed).
    for task in TASKS:
        r = run_episode(EpisodeSpec(task, 0.5, seed=-1))
        figs[f"regression_{task}_success"] = (1.0 if r["outcome"] == "success" else 0.0, "bool")
    out = HERE / "success_smoke"
    if out.exists():
        shutil.rmtree(out)
    specs = matrix(SMOKE_EPISODES, ntus=SMOKE_NTU, sbm_ntus=(), enhance_off_ntus=())
    t0 = time.perf_counter()
    run_matrix(specs, out / "episodes.csv", workers=2, progress=False)
    figs["success_smoke_wall_s"] = (time.perf_counter() - t0, "s")
    rows = load_rows(out / "episodes.csv")
    cpu = sorted(float(x["cpu_s"]) for x in rows)
    figs["success_smoke_cpu_s"] = (sum(cpu), "s")
    figs["success_episode_cpu_s_median"] = (cpu[len(cpu) // 2], "s")
    cmd = "make bench (bench/bench_mission.py: 1 layout a cell, 0.5 and 10 NTU, DBM and the two oracles)"
    (out / "table.md").write_text(markdown(rows, cmd))
    plot(rows, out / "success_vs_turbidity.png")
    figs.update(figures(rows))
    record(figs)


if __name__ == "__main__":
    main()
