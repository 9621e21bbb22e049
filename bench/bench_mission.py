"""Mission figures: the demo's wall time, wall seconds per sim minute for the Zenoh and the in-process
paths (same scenario and seed, the same work), where that time goes, and the benchmark's throughput.

- episode_wall_s_per_sim_min_zenoh(_running): the demo through Zenoh in lockstep (with / without
  starting and stopping the processes), medians of ZENOH_RUNS; the median run gives the breakdown.
  episode_wall_s_per_sim_min_inprocess: the same episode in one process doing the same work
  (recorder on, so the same frames rendered and enhanced, the same metrics, the same records);
  _inprocess_norecord: as the benchmark sweep runs it (no recording).
  Medians of IN_PROCESS_RUNS; zenoh_vs_inprocess_ratio from the same run.
- lockstep_ms_per_sim_s_zenoh_<process>: CPU milliseconds each process spent per simulated second
  over the Zenoh episode (from /proc, hand-out to verdict); _zenoh_wall: wall ms per sim s;
  _zenoh_wait: the wall time no process's CPU covers (hops, wake-ups, scheduling; 0 when the
  processes overlap on the cores more than they wait).
  lockstep_ms_per_sim_s_inprocess_<component>: wall ms per sim s in each service's poll of the
  in-process episode, bus deliveries apart (`bus`), loop overhead (`loop`).
- frames_rendered_*, frames_enhanced_*, quality_metrics_*, records_*: the work each path did.
- bench_episodes_per_min_1_worker / _all_workers: the same BENCH_EPISODES episodes of the sweep
  with one worker and with one per core available (`bench_workers`).
- regression_<task>_success: the fixed library scenarios, seed-pinned regression cases.

The smoke run (bench/success_smoke/) is every task family x {0.5, 10} NTU x {DBM, perception
oracle, map oracle}, one layout a cell: it has to fit `make bench`'s budget (15 minutes on 2
cores in all). An episode costs about 0.12 CPU-s per sim second: median 3.1 CPU-s for one that
succeeds, 17.5-18.8 for one that runs to the 150 s time limit (measured over 205 validation
episodes, bench/success_validation/), so the smoke is about 700 CPU-s (6 minutes on 2 cores). The
short table, >= 10 layouts a cell over the whole matrix (1920 episodes, about 22,700 CPU-s from the
same medians: 3 hours on 2 cores), is its own target, `make bench-success` (bench/success_short/).
"""

from __future__ import annotations

import io
import os
import shutil
import statistics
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
from services.mission.inprocess import options_for, run_composed, run_episode
from services.mission.runner import MissionOptions, overrides, run_mission
from services.recorder.mcap_log import read_recording
from shared.scenario import load_scenario

HERE = Path(__file__).resolve().parent
SMOKE_EPISODES = 1
SMOKE_NTU = (0.5, 10.0)
IN_PROCESS_RUNS = 3
ZENOH_RUNS = 3  # the Zenoh episode's speed varies with the machine's load more than the in-process one's
BENCH_EPISODES = 8


def per_sim_minute(wall_s: float, sim_s: float) -> float:
    return wall_s / (sim_s / 60.0) if sim_s > 0 else float("nan")


def work_done(recording: Path) -> dict[str, int]:
    """Frames rendered and enhanced, metrics computed and records written, read from a recording."""
    out = {"frames_rendered": 0, "frames_enhanced": 0, "quality_metrics": 0, "records": 0}
    for r in read_recording(recording):
        out["records"] += 1
        if r.topic.endswith("/camera/raw"):
            out["frames_rendered"] += 1
        elif r.topic.endswith("/camera/enhanced"):
            out["frames_enhanced"] += 1
            out["quality_metrics"] += 1 if r.data.get("uiqm_raw", 0.0) != 0.0 else 0
    return out


def available_cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def main() -> None:
    figs: dict[str, tuple[float, str]] = {}
    tmp = Path(tempfile.mkdtemp(prefix="uvla-bench-mission-"))
    try:
        sc = load_scenario("case_study")
        demos, demo_walls = [], []
        for i in range(ZENOH_RUNS):
            t0 = time.perf_counter()
            demos.append(
                run_mission(
                    MissionOptions(text=sc.mission, report_dir=str(tmp / f"demo{i}")), out=io.StringIO()
                )
            )
            demo_walls.append(time.perf_counter() - t0)
        # The run of median steady-state speed speaks for all (its breakdown, its recording).
        running = [per_sim_minute(d.run_wall_s, d.sim_s) for d in demos]
        k = running.index(statistics.median(running))
        demo = demos[k]
        figs["demo_wall_s"] = (statistics.median(demo_walls), "s")
        figs["demo_success"] = (1.0 if all(d.status == "success" for d in demos) else 0.0, "bool")
        figs["episode_wall_s_per_sim_min_zenoh"] = (
            statistics.median(per_sim_minute(d.wall_s, d.sim_s) for d in demos),
            "s",
        )
        # The same run without starting and stopping the ten processes: the steady-state figure.
        zen_min = running[k]
        figs["episode_wall_s_per_sim_min_zenoh_running"] = (zen_min, "s")
        per_s = 1e3 / demo.sim_s
        for name, cpu_s in sorted(demo.run_cpu_s.items()):
            figs[f"lockstep_ms_per_sim_s_zenoh_{name}"] = (cpu_s * per_s, "ms CPU per sim s")
        wall_ms = demo.run_wall_s * per_s
        figs["lockstep_ms_per_sim_s_zenoh_wall"] = (wall_ms, "ms wall per sim s")
        cpu_ms = sum(demo.run_cpu_s.values()) * per_s
        figs["lockstep_ms_per_sim_s_zenoh_cpu_total"] = (cpu_ms, "ms CPU per sim s, all processes")
        figs["lockstep_ms_per_sim_s_zenoh_wait"] = (max(0.0, wall_ms - cpu_ms), "ms wall per sim s")
        if demo.recording is not None:
            for k, v in work_done(demo.recording).items():
                figs[f"{k}_zenoh"] = (float(v), "per episode")

        spec = EpisodeSpec("case_study", sc.water.turbidity_ntu, seed=sc.seed)
        opts = options_for(spec)
        for label, record_dir in (("", "rec"), ("_norecord", "")):
            walls, sims, parts = [], [], []
            for i in range(IN_PROCESS_RUNS):
                timings: dict[str, float] = {}
                rdir = str(tmp / f"{record_dir}{i}") if record_dir else ""
                t0 = time.perf_counter()
                row = run_composed(opts, overrides(opts), record_dir=rdir, timings=timings)
                walls.append(time.perf_counter() - t0)
                sims.append(float(row["sim_s"]))
                parts.append(timings)
            k = walls.index(statistics.median(walls))
            figs[f"episode_wall_s_per_sim_min_inprocess{label}"] = (per_sim_minute(walls[k], sims[k]), "s")
            if not label:
                for name, s in sorted(parts[k].items()):
                    figs[f"lockstep_ms_per_sim_s_inprocess_{name}"] = (s * 1e3 / sims[k], "ms wall per sim s")
                recs = sorted((tmp / f"{record_dir}{k}").glob("*.mcap"))
                if recs:
                    for key, v in work_done(recs[0]).items():
                        figs[f"{key}_inprocess"] = (float(v), "per episode")
        ip = figs["episode_wall_s_per_sim_min_inprocess"][0]
        figs["zenoh_vs_inprocess_ratio"] = (zen_min / ip, "x (running, same work)")
        figs["inprocess_vs_zenoh_speedup"] = (figs["episode_wall_s_per_sim_min_zenoh"][0] / ip, "x")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    # The sweep's throughput: the same episodes with one worker and with every core available.
    cores = available_cores()
    specs = matrix(SMOKE_EPISODES, ntus=SMOKE_NTU, sbm_ntus=(), enhance_off_ntus=())
    sample = specs[:: max(1, len(specs) // BENCH_EPISODES)][:BENCH_EPISODES]  # across tasks and turbidities
    figs["bench_workers"] = (float(cores), "workers (cores available)")
    for label, workers in (("1_worker", 1), ("all_workers", cores)):
        with tempfile.TemporaryDirectory(prefix="uvla-bench-throughput-") as d:
            t0 = time.perf_counter()
            run_matrix(sample, Path(d) / "episodes.csv", workers=workers, progress=False)
            figs[f"bench_episodes_per_min_{label}"] = (
                len(sample) * 60.0 / (time.perf_counter() - t0),
                "episodes/min",
            )

    # The fixed library scenarios: seed-pinned regression cases (DBM, clear water, the scenario's seed).
    for task in TASKS:
        r = run_episode(EpisodeSpec(task, 0.5, seed=-1))
        figs[f"regression_{task}_success"] = (1.0 if r["outcome"] == "success" else 0.0, "bool")
    out = HERE / "success_smoke"
    if out.exists():
        shutil.rmtree(out)
    specs = matrix(SMOKE_EPISODES, ntus=SMOKE_NTU, sbm_ntus=(), enhance_off_ntus=())
    t0 = time.perf_counter()
    run_matrix(specs, out / "episodes.csv", workers=cores, progress=False)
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
