"""Mission figures: the demo's wall time, wall seconds per sim minute for the in-process and the
Zenoh paths (same scenario and seed), and the short success benchmark.

The short benchmark (a few episodes per cell, main table only) writes its CSV and table to
bench/success_short/; the full one is `uvla bench success` (see the README).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from bench.common import record
from services.mission.benchmark import EpisodeSpec, load_rows, markdown, matrix, plot, rates, run_matrix
from services.mission.inprocess import run_episode
from services.mission.runner import MissionOptions, run_mission
from shared.scenario import load_scenario

HERE = Path(__file__).resolve().parent
SHORT_EPISODES = 3
SHORT_NTU = (0.5, 18.0)


def per_sim_minute(wall_s: float, sim_s: float) -> float:
    return wall_s / (sim_s / 60.0) if sim_s > 0 else float("nan")


def main() -> None:
    figures: dict[str, tuple[float, str]] = {}
    tmp = Path(tempfile.mkdtemp(prefix="uvla-bench-mission-"))
    try:
        sc = load_scenario("case_study")
        t0 = time.perf_counter()
        demo = run_mission(MissionOptions(text=sc.mission, report_dir=str(tmp / "demo")))
        figures["demo_wall_s"] = (time.perf_counter() - t0, "s")
        figures["demo_success"] = (1.0 if demo.status == "success" else 0.0, "bool")
        figures["episode_wall_s_per_sim_min_zenoh"] = (per_sim_minute(demo.wall_s, demo.sim_s), "s")
        # The same run without starting and stopping the ten processes: the steady-state figure.
        figures["episode_wall_s_per_sim_min_zenoh_running"] = (per_sim_minute(demo.run_wall_s, demo.sim_s), "s")
        spec = EpisodeSpec("case_study", sc.water.turbidity_ntu, seed=sc.seed)
        t0 = time.perf_counter()
        r = run_episode(spec)
        wall = time.perf_counter() - t0
        figures["episode_wall_s_per_sim_min_inprocess"] = (per_sim_minute(wall, float(r["sim_s"])), "s")
        figures["inprocess_vs_zenoh_speedup"] = (
            figures["episode_wall_s_per_sim_min_zenoh"][0] / figures["episode_wall_s_per_sim_min_inprocess"][0], "x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out = HERE / "success_short"
    if out.exists():
        shutil.rmtree(out)
    specs = matrix(SHORT_EPISODES, ntus=SHORT_NTU, ablations=False)
    t0 = time.perf_counter()
    run_matrix(specs, out / "episodes.csv", workers=2, progress=False)
    figures["success_short_wall_s"] = (time.perf_counter() - t0, "s")
    rows = load_rows(out / "episodes.csv")
    cmd = "make bench (bench/bench_mission.py: 3 episodes a cell, 0.5 and 18 NTU, no ablations)"
    (out / "table.md").write_text(markdown(rows, cmd))
    plot(rows, out / "success_vs_turbidity.png")
    for (task, ntu, mode, ctrl, enh), (k, n) in sorted(rates(rows).items()):
        if ctrl == "mpc" and enh == "on":
            figures[f"success_rate_{task}_{ntu}ntu_{mode}"] = (k / n, "ratio")
    record(figures)


if __name__ == "__main__":
    main()
