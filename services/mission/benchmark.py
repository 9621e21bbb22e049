"""`uvla bench success`: the paper's success-rate table, in simulation, with statistics.

A matrix of seeded episodes (task x turbidity x brain mode, plus controller and enhancement
ablations) runs in worker processes, one in-process episode at a time (`services.mission.inprocess`:
the same service logic on an in-memory bus, the link charged in sim time). Every finished episode
is appended to a CSV at once, so an interrupted run resumes where it stopped. The summary is a
Markdown table of success rates with Wilson 95 % intervals beside the paper's Table 1, and plots of
success against turbidity per task and mode.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import multiprocessing as mp
import os
import sys
import time
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

TASKS: dict[str, str] = {
    "letter": "letter_choice",  # distinguish the letter
    "object": "open_water_target",  # go to an object
    "tunnel": "tunnel",  # go through a tunnel
    "avoid": "obstacle_target",  # go to an object and avoid an obstacle
    "case_study": "case_study",
}
TURBIDITY_NTU = (0.5, 5.0, 10.0, 18.0)
LOW_LIGHT_FROM_NTU = 18.0  # the high end is also dim: surface irradiance scaled down
LOW_LIGHT_IRRADIANCE = 0.35
MODES = ("dbm", "sbm")
ABLATION_NTU = (0.5, 18.0)

# The paper's Table 1 (success %): QUAR-VLA in simulation and UnderwaterVLA on the real vehicle,
# per task family. Ours is simulation with the embedded rule-based brain: same tasks, not the same numbers.
PAPER_TABLE1 = {
    "letter": (66, 85),
    "object": (60, 80),
    "tunnel": (53, 80),
    "avoid": (41, 60),
}

CSV_FIELDS = (
    "key", "task", "scenario", "ntu", "mode", "controller", "enhance", "seed", "outcome", "reason", "steps",
    "sim_s", "wall_s", "collisions", "path_m", "energy_j", "model_calls", "link_bytes", "fallbacks", "link",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    task: str
    ntu: float
    mode: str = "dbm"
    controller: str = "mpc"
    enhance: bool = True
    seed: int = 0
    # "" the scenario's surface windows and the stack's link profiles; "submerged" (or
    # "submerged:<profile>", e.g. submerged:acoustic_fsk80): no surface window, only the underwater
    # link from t=0, so the plan is requested and delivered over the acoustic modem.
    link: str = ""

    @property
    def scenario(self) -> str:
        return TASKS[self.task]

    @property
    def low_light(self) -> bool:
        return self.ntu >= LOW_LIGHT_FROM_NTU

    @property
    def key(self) -> str:
        key = f"{self.task}|{self.ntu:g}|{self.mode}|{self.controller}|{'on' if self.enhance else 'off'}|{self.seed}"
        return f"{key}|{self.link}" if self.link else key


def matrix(episodes: int, tasks: Sequence[str] = tuple(TASKS), ntus: Sequence[float] = TURBIDITY_NTU,
           ablations: bool = True, seed0: int = 1000, modes: Sequence[str] = MODES,
           link: str = "") -> list[EpisodeSpec]:  # fmt: skip
    """Main table (MPC, enhancement on) and, at 0.5 and 18 NTU, the PID and enhancement-off ablations.

    `link`: EpisodeSpec.link for every episode ("submerged[:<profile>]": the plan crosses the modem only).
    """
    specs: list[EpisodeSpec] = []
    for task in tasks:
        for ntu in ntus:
            for mode in modes:
                specs += [EpisodeSpec(task, ntu, mode, seed=seed0 + i, link=link) for i in range(episodes)]
            if ablations and ntu in ABLATION_NTU:
                specs += [EpisodeSpec(task, ntu, "dbm", controller="pid", seed=seed0 + i, link=link)
                          for i in range(episodes)]  # fmt: skip
                specs += [EpisodeSpec(task, ntu, "dbm", enhance=False, seed=seed0 + i, link=link)
                          for i in range(episodes)]  # fmt: skip
    return specs


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    with open(path, newline="") as fh:
        return {row["key"] for row in csv.DictReader(fh)}


def _run_one(spec: EpisodeSpec) -> dict[str, object]:
    from services.mission.inprocess import run_episode

    t0 = time.perf_counter()
    try:
        r = run_episode(spec)
        row = dict(r)
    except Exception as e:  # an episode that errors is recorded as such, never silently skipped
        row = {"outcome": "error", "reason": f"{type(e).__name__}: {e}"[:300]}
    row.update(key=spec.key, task=spec.task, scenario=spec.scenario, ntu=spec.ntu, mode=spec.mode,
               controller=spec.controller, enhance="on" if spec.enhance else "off", seed=spec.seed, link=spec.link,
               wall_s=round(time.perf_counter() - t0, 3))  # fmt: skip
    return row


def run_matrix(specs: Iterable[EpisodeSpec], out_csv: Path, workers: int, progress: bool = True) -> int:
    """Run every spec not yet in `out_csv` (resumable); returns how many ran now."""
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    done = done_keys(out_csv)
    todo = [s for s in specs if s.key not in done]
    new_file = not out_csv.exists()
    with open(out_csv, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if new_file:
            w.writeheader()
        if not todo:
            return 0
        ctx = mp.get_context("spawn")  # zenoh and CasADi are not fork-safe
        with ctx.Pool(max(1, workers)) as pool:
            for i, row in enumerate(pool.imap_unordered(_run_one, todo), 1):
                w.writerow(row)
                fh.flush()
                if progress:
                    print(f"[{i}/{len(todo)}] {row['key']}: {row['outcome']} {row.get('reason', '')}"[:160], flush=True)
    return len(todo)


def load_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def rates(rows: Sequence[dict[str, str]]) -> dict[tuple[str, str, str, str, str], tuple[int, int]]:
    """(task, ntu, mode, controller, enhance) -> (successes, episodes)."""
    out: dict[tuple[str, str, str, str, str], list[int]] = defaultdict(lambda: [0, 0])
    for r in rows:
        cell = out[(r["task"], f"{float(r['ntu']):g}", r["mode"], r["controller"], r["enhance"])]
        cell[0] += r["outcome"] == "success"
        cell[1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


def _cell(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] (n={n})" if n else "-"


def markdown(rows: Sequence[dict[str, str]], command: str) -> str:
    r = rates(rows)
    tasks = [t for t in TASKS if any(k[0] == t for k in r)]
    ntus = sorted({k[1] for k in r}, key=float)
    modes = [m for m in MODES if any(k[2] == m for k in r)]
    links = sorted({x.get("link") or "" for x in rows})
    lines = [
        "# Success rates: simulation, embedded rule-based brain",
        "",
        "Simulation (this repo's physics, camera and link models) with the embedded rule-based vision",
        "policy and planner behind the OpenAI-compatible API - not the paper's models or vehicle. Success %",
        "with Wilson 95 % intervals. MPC and enhancement on unless the table says otherwise.",
        f"Made by: `{command}`",
        *([f"Link: {', '.join(x or 'the scenario surface windows' for x in links)} (submerged: no surface window,"
           " the plan is asked for and delivered over the underwater link only)."] if links != [""] else []),
        "",
        "## Main table: task x turbidity x brain mode",
        "",
        "| task | mode | " + " | ".join(f"{n} NTU" for n in ntus) + " | paper: QUAR-VLA sim | paper: UnderwaterVLA real |",
        "| --- | --- | " + " | ".join("---" for _ in ntus) + " | --- | --- |",
    ]
    for t in tasks:
        for mode in modes:
            cells = [_cell(*r.get((t, n, mode, "mpc", "on"), (0, 0))) for n in ntus]
            paper = PAPER_TABLE1.get(t)
            p_sim, p_real = (f"{paper[0]} %", f"{paper[1]} %") if paper and mode == "dbm" else ("", "")
            lines.append(f"| {t} | {mode.upper()} | " + " | ".join(cells) + f" | {p_sim} | {p_real} |")
    lines += ["", "## Ablations (DBM)", "", "| task | NTU | MPC + enhance | PID + enhance | MPC, enhance off |",
              "| --- | --- | --- | --- | --- |"]  # fmt: skip
    for t in tasks:
        for n in ntus:
            if (t, n, "dbm", "pid", "on") not in r and (t, n, "dbm", "mpc", "off") not in r:
                continue
            lines.append(f"| {t} | {n} | {_cell(*r.get((t, n, 'dbm', 'mpc', 'on'), (0, 0)))} | "
                         f"{_cell(*r.get((t, n, 'dbm', 'pid', 'on'), (0, 0)))} | "
                         f"{_cell(*r.get((t, n, 'dbm', 'mpc', 'off'), (0, 0)))} |")  # fmt: skip
    errors = sum(1 for x in rows if x["outcome"] == "error")
    lines += ["", f"{len(rows)} episodes, {errors} errored (counted as failures)."]
    return "\n".join(lines) + "\n"


def plot(rows: Sequence[dict[str, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = rates(rows)
    tasks = [t for t in TASKS if any(k[0] == t for k in r)]
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.2 * len(tasks), 3.2), sharey=True, squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        for mode, style in (("dbm", "o-"), ("sbm", "s--")):
            pts = sorted((float(k[1]), v) for k, v in r.items() if k[0] == t and k[2] == mode and k[3:] == ("mpc", "on"))
            if not pts:
                continue
            xs = [p[0] for p in pts]
            ys = [100 * v[0] / v[1] for _, v in pts]
            lo = [100 * (v[0] / v[1] - wilson(*v)[0]) for _, v in pts]
            hi = [100 * (wilson(*v)[1] - v[0] / v[1]) for _, v in pts]
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt=style, capsize=3, label=mode.upper())
        ax.set_title(t)
        ax.set_xlabel("turbidity (NTU)")
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success (%)")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla bench success", description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=50, help="episodes per cell")
    p.add_argument("--tasks", default=",".join(TASKS), help=f"comma-separated task families (default all: {', '.join(TASKS)})")
    p.add_argument("--ntu", default=",".join(f"{n:g}" for n in TURBIDITY_NTU), help="comma-separated turbidities (NTU)")
    p.add_argument("--modes", default=",".join(MODES), help="comma-separated brain modes (default dbm,sbm)")
    p.add_argument("--link", default="", metavar="submerged[:PROFILE]",
                   help="no surface window: the plan is asked for and delivered over the underwater link only")
    p.add_argument("--no-ablations", action="store_true", help="leave out the PID and enhancement-off ablations")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="episodes run in parallel (default: one per CPU)")
    p.add_argument("--out", default="out/bench_success", help="directory for episodes.csv, table.md, plot")
    p.add_argument("--summary-only", action="store_true", help="rebuild the table from the CSV")
    args = p.parse_args(argv)
    tasks = [t for t in args.tasks.split(",") if t]
    bad = [t for t in tasks if t not in TASKS]
    if bad:
        print(f"unknown task {bad[0]!r}; tasks: {', '.join(TASKS)}", file=sys.stderr)
        return 2
    modes = [m for m in args.modes.split(",") if m]
    if not modes or any(m not in MODES for m in modes):
        print(f"--modes {args.modes!r}: a comma-separated subset of {', '.join(MODES)}", file=sys.stderr)
        return 2
    if args.link.partition(":")[0] not in ("", "submerged"):
        print(f"--link {args.link!r}: 'submerged' or 'submerged:<profile>'", file=sys.stderr)
        return 2
    out = Path(args.out)
    csv_path = out / "episodes.csv"
    if not args.summary_only:
        specs = matrix(args.episodes, tasks, [float(x) for x in args.ntu.split(",")], not args.no_ablations,
                       modes=modes, link=args.link)  # fmt: skip
        t0 = time.perf_counter()
        ran = run_matrix(specs, csv_path, args.workers)
        print(f"{ran} episodes in {time.perf_counter() - t0:.0f} s ({len(specs) - ran} already done)")
    rows = load_rows(csv_path)
    command = "uvla bench success " + " ".join(argv if argv is not None else sys.argv[1:])
    (out / "table.md").write_text(markdown(rows, command.strip()))
    plot(rows, out / "success_vs_turbidity.png")
    print((out / "table.md").read_text())
    return 0
