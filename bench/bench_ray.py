"""Ray's cost for the success sweep: the same episodes on the local pool and as Ray tasks on a local
Ray cluster (`uvla bench success --ray local`), same machine, same parallelism.

Figures: `bench_episodes_per_min_local` and `bench_episodes_per_min_ray_local`, end to end as a
user runs the sweep (the local pool spawning its worker processes, Ray starting its local cluster
and workers: both included), `bench_ray_overhead_per_episode_s` (the difference of those two
sweep times per episode; it shrinks with the sweep's length, as the start is paid once) and
`bench_ray_local_start_s` (ray.init starting the local cluster, its part of Ray's time). The
episode set is the test's: four generated letter layouts with the map oracle (1-4 CPU-s each),
two at a time; each backend runs it REPS times, interleaved, medians reported. The rows of both
backends are compared too (they must be equal but for the timings).
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

from bench.common import median, record
from services.mission.benchmark import LocalPool, load_rows, matrix, run_matrix

WORKERS = 2
REPS = 2
TIMING = ("wall_s", "cpu_s", "scenario")


def episodes() -> list:
    return matrix(4, ["letter"], [0.5], ["oracle_map"], [], [])


def _sweep(out: Path, executor: object) -> float:
    t0 = time.perf_counter()
    ran = run_matrix(episodes(), out / "episodes.csv", progress=False, executor=executor)  # type: ignore[arg-type]
    assert ran == len(episodes()), f"{ran} of {len(episodes())} episodes ran"
    return time.perf_counter() - t0


def _rows(out: Path) -> dict[str, dict[str, str]]:
    return {
        r["key"]: {k: v for k, v in r.items() if k not in TIMING} for r in load_rows(out / "episodes.csv")
    }


def main() -> None:
    from services.mission.ray_backend import RayOptions, RayPool

    n = len(episodes())
    tmp = Path(tempfile.mkdtemp(prefix="uvla-bench-ray-"))
    local_s, ray_s, start_s = [], [], []
    try:
        for rep in range(REPS):  # interleaved, so a change of load hits both alike
            local_s.append(_sweep(tmp / f"local{rep}", LocalPool(WORKERS)))
            pool = RayPool(RayOptions(address="local", local_cpus=WORKERS))
            ray_s.append(_sweep(tmp / f"ray{rep}", pool))
            start_s.append(pool.init_s)
        same = _rows(tmp / "local0") == _rows(tmp / "ray0")
        print(f"  rows equal (local pool vs Ray): {same}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    record(
        {
            "bench_episodes_per_min_local": (60.0 * n / median(local_s), "episodes/min"),
            "bench_episodes_per_min_ray_local": (60.0 * n / median(ray_s), "episodes/min"),
            "bench_ray_overhead_per_episode_s": ((median(ray_s) - median(local_s)) / n, "s"),
            "bench_ray_local_start_s": (median(start_s), "s"),
            "bench_ray_rows_equal_local": (1.0 if same else 0.0, "bool"),
        }
    )


if __name__ == "__main__":
    main()
