"""`uvla bench success`: the success-rate table on procedural layouts, with statistics and ceilings.

Every cell is task family x turbidity x brain: the embedded dual brain (DBM), the two benchmark-only
ceilings (services/mission/evaluation/oracles.py: the perception oracle and the map oracle, driving
the same cerebellum -> MPC -> simulator loop), the single-brain baseline (SBM) at 0.5 and 10 NTU and
the DBM with enhancement off at 5 and 10 NTU. The layouts are drawn by seed from the generators
(services/mission/evaluation/generators.py): episode i of every cell uses the layout of seed
seed0 + i, so the cells compare on the same worlds. The fixed library scenarios (TASKS) stay as
seed-pinned regression cases (`--fixed`).

Episodes run in worker processes, one in-process episode at a time (`services.mission.inprocess`:
the same service logic on an in-memory bus, the link charged in sim time); each layout is written
to `<out>/layouts/<family>_<seed>.toml` and passed to the services by path. Every finished episode
is appended to a CSV at once, so an interrupted run resumes where it stopped. The summary is a
Markdown table of success rates with Wilson 95 % intervals, collisions and time-outs counted
apart, the enhancement difference with Newcombe's 95 % interval, and a plot per family.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import math
import multiprocessing as mp
import os
import sys
import time
from collections import defaultdict
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

from services.mission.evaluation.generators import FAMILIES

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
BRAINS = ("dbm", "oracle_perception", "oracle_map")  # the main table's rows per family
ORACLES = ("oracle_perception", "oracle_map")
MODES = ("dbm", "sbm", *ORACLES)
SBM_NTU = (0.5, 10.0)
ENHANCE_OFF_NTU = (5.0, 10.0)
SEED0 = 1000

# The paper's Table 1 (success %): QUAR-VLA in simulation and UnderwaterVLA on the real vehicle,
# per task family. Ours is simulation with the embedded rule-based brain: same tasks, not the same numbers.
PAPER_TABLE1 = {
    "letter": (66, 85),
    "object": (60, 80),
    "tunnel": (53, 80),
    "avoid": (41, 60),
}

CSV_FIELDS = (
    "key",
    "task",
    "layout",
    "scenario",
    "ntu",
    "mode",
    "controller",
    "enhance",
    "seed",
    "outcome",
    "kind",
    "reason",
    "steps",
    "sim_s",
    "wall_s",
    "cpu_s",
    "collisions",
    "path_m",
    "energy_j",
    "model_calls",
    "link_bytes",
    "fallbacks",
    "link",
)


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode. layout "generated": the generator's layout of `task` for `seed`; "fixed": the
    library scenario TASKS[task] (seed -1: the scenario's own)."""

    task: str
    ntu: float
    mode: str = "dbm"  # dbm | sbm | oracle_perception | oracle_map
    controller: str = "mpc"
    enhance: bool = True
    seed: int = 0
    layout: str = "fixed"
    # "" the scenario's surface windows and the stack's link profiles; "submerged" (or
    # "submerged:<profile>", e.g. submerged:acoustic_fsk80): no surface window, only the underwater
    # link from t=0, so the plan is requested and delivered over the acoustic modem.
    link: str = ""

    @property
    def link_options(self) -> tuple[str, str]:
        """(underwater profile, link_emu surfacing) for MissionOptions; ("", "") the stack's."""
        mode, _, profile = self.link.partition(":")
        if mode not in ("", "submerged"):
            raise ValueError(f"episode link {self.link!r}: '' or 'submerged[:<profile>]'")
        return profile, ("never" if mode == "submerged" else "")

    @property
    def scenario(self) -> str:
        return TASKS[self.task] if self.layout == "fixed" else f"{self.task}_{self.seed}"

    @property
    def low_light(self) -> bool:
        return self.ntu >= LOW_LIGHT_FROM_NTU

    @property
    def oracle(self) -> bool:
        return self.mode in ORACLES

    @property
    def key(self) -> str:
        key = (
            f"{self.task}|{self.layout}|{self.ntu:g}|{self.mode}|{self.controller}|"
            f"{'on' if self.enhance else 'off'}|{self.seed}"
        )
        return f"{key}|{self.link}" if self.link else key


def matrix(
    episodes: int,
    tasks: Sequence[str] = tuple(FAMILIES),
    ntus: Sequence[float] = TURBIDITY_NTU,
    brains: Sequence[str] = BRAINS,
    sbm_ntus: Sequence[float] = SBM_NTU,
    enhance_off_ntus: Sequence[float] = ENHANCE_OFF_NTU,
    seed0: int = SEED0,
    layout: str = "generated",
    link: str = "",
) -> list[EpisodeSpec]:
    """The main table (family x NTU x brain) plus the SBM and enhancement-off cells, seeds seed0.."""
    specs: list[EpisodeSpec] = []
    seeds = range(seed0, seed0 + episodes)
    for task in tasks:
        for ntu in ntus:
            for brain in brains:
                specs += [EpisodeSpec(task, ntu, brain, seed=s, layout=layout, link=link) for s in seeds]
        for ntu in sbm_ntus:
            specs += [EpisodeSpec(task, ntu, "sbm", seed=s, layout=layout, link=link) for s in seeds]
        for ntu in enhance_off_ntus:
            specs += [
                EpisodeSpec(task, ntu, "dbm", enhance=False, seed=s, layout=layout, link=link) for s in seeds
            ]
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


def newcombe(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float, float]:
    """Difference p1 - p2 of two proportions with Newcombe's hybrid score 95 % interval (method 10)."""
    if not n1 or not n2:
        return (math.nan, -1.0, 1.0)
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson(k1, n1)
    l2, u2 = wilson(k2, n2)
    d = p1 - p2
    return (d, d - math.sqrt((p1 - l1) ** 2 + (u2 - p2) ** 2), d + math.sqrt((u1 - p1) ** 2 + (p2 - l2) ** 2))


def classify(outcome: str, reason: str) -> str:
    """success | collision | timeout | avoid | declared (a wrong or early declaration) | error | other."""
    if outcome == "success":
        return "success"
    if outcome == "error":
        return "error"
    r = reason.lower()
    if r.startswith("collision"):
        return "collision"
    if "time limit" in r or "wall-clock limit" in r:
        return "timeout"
    if r.startswith("came within"):
        return "avoid"
    if "declared" in r or "wrong answer" in r or "not found" in r:
        return "declared"
    return "other"


def done_keys(path: Path) -> set[str]:
    if not path.exists():
        return set()
    with open(path, newline="") as fh:
        return {row["key"] for row in csv.DictReader(fh)}


def episode_inputs(spec: EpisodeSpec, layout_dir: Path) -> tuple[Any, Any, Any]:
    """(MissionOptions, per-service overrides, executor factory or None) for one episode."""
    from services.mission.runner import MissionOptions, overrides

    factory = None
    if spec.layout == "generated":
        from services.mission.evaluation.generators import generate, write_scenario

        lay = generate(spec.task, spec.seed)
        path = layout_dir / f"{lay.scenario.name}.toml"
        if not path.exists():
            write_scenario(lay.scenario, path)
        scenario, text = str(path), lay.mission
        if spec.oracle:
            from services.mission.evaluation.oracles import make_oracle

            factory = functools.partial(make_oracle, spec.mode, lay.scenario, lay.spec, ntu=spec.ntu)
    else:
        from shared.scenario import load_scenario

        if spec.oracle:
            raise ValueError("the oracles run on generated layouts only (they need the typed mission)")
        scenario, text = TASKS[spec.task], load_scenario(TASKS[spec.task]).mission
    # An oracle decides for the whole mission: the cerebellum runs it as one (no cloud plan).
    mode = "sbm" if spec.oracle else spec.mode
    profile, surfacing = spec.link_options
    opts = MissionOptions(
        text=text,
        scenario=scenario,
        mode=mode,
        controller=spec.controller,
        enhance=spec.enhance,
        turbidity_ntu=spec.ntu,
        seed=spec.seed,
        link=profile,
        surfacing=surfacing,
    )
    sets = overrides(opts)
    if spec.low_light:
        sets["camera"].append(f"irradiance_scale={LOW_LIGHT_IRRADIANCE}")
    return opts, sets, (None if factory is None else (lambda bus: factory(bus=bus)))


def _run_one(spec: EpisodeSpec, layout_dir: Path) -> dict[str, object]:
    from services.mission.inprocess import run_composed

    t0, c0 = time.perf_counter(), time.process_time()
    try:
        opts, sets, executor = episode_inputs(spec, layout_dir)
        row = dict(run_composed(opts, sets, executor=executor))
        row["scenario"] = str(opts.scenario)
    except Exception as e:  # an episode that errors is recorded as such, never silently skipped
        row = {"outcome": "error", "reason": f"{type(e).__name__}: {e}"[:300], "scenario": spec.scenario}
    row.update(
        key=spec.key,
        task=spec.task,
        layout=spec.layout,
        link=spec.link,
        ntu=spec.ntu,
        mode=spec.mode,
        controller=spec.controller,
        enhance="on" if spec.enhance else "off",
        seed=spec.seed,
        kind=classify(str(row["outcome"]), str(row.get("reason", ""))),
        wall_s=round(time.perf_counter() - t0, 3),
        cpu_s=round(time.process_time() - c0, 3),
    )
    return row


class LocalPool:
    """The episodes in `workers` spawned processes on this machine, each finished row as it comes."""

    def __init__(self, workers: int) -> None:
        self.workers = max(1, workers)
        self.failed: list[tuple[EpisodeSpec, str]] = []  # never filled: _run_one records its own errors

    def run(self, specs: Sequence[EpisodeSpec], layout_dir: Path) -> Iterator[dict[str, object]]:
        run = functools.partial(_run_one, layout_dir=layout_dir)
        ctx = mp.get_context("spawn")  # zenoh and CasADi are not fork-safe
        with ctx.Pool(self.workers) as pool:
            yield from pool.imap_unordered(run, specs)


class Executor(Protocol):
    """Where the episodes run: `LocalPool` here, `services.mission.ray_backend.RayPool` on a Ray cluster.
    `run` yields the CSV row of each finished episode (any order); an episode the backend could not
    run at all (a lost cluster) is left out of the rows and listed in `failed`, so a resume runs it."""

    failed: list[tuple[EpisodeSpec, str]]

    def run(self, specs: Sequence[EpisodeSpec], layout_dir: Path) -> Iterator[dict[str, object]]: ...


def _trim_partial_row(path: Path) -> None:
    """Cut a last line left half-written by a killed run, so the resume appends whole rows only."""
    if not path.exists() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        fh.seek(-1, os.SEEK_END)
        if fh.read(1) == b"\n":
            return
        fh.seek(0)
        data = fh.read()
        fh.truncate(data.rfind(b"\n") + 1)


def run_matrix(
    specs: Iterable[EpisodeSpec],
    out_csv: Path,
    workers: int = 1,
    progress: bool = True,
    executor: Executor | None = None,
) -> int:
    """Run every spec not yet in `out_csv` (resumable) on `executor` (default: a LocalPool of
    `workers`); returns how many ran now."""
    out_csv.parent.mkdir(parents=True, exist_ok=True)
    _trim_partial_row(out_csv)
    done = done_keys(out_csv)
    todo = [s for s in specs if s.key not in done]
    new_file = not out_csv.exists() or out_csv.stat().st_size == 0
    executor = executor or LocalPool(workers)
    ran = 0
    with open(out_csv, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if new_file:
            w.writeheader()
            fh.flush()
        if not todo:
            return 0
        # Absolute: a Ray worker runs in another directory (and writes the same layout file there).
        for i, row in enumerate(executor.run(todo, (out_csv.parent / "layouts").resolve()), 1):
            w.writerow(row)
            fh.flush()
            ran += 1
            if progress:
                print(
                    f"[{i}/{len(todo)}] {row['key']}: {row['outcome']} {row.get('reason', '')}"[:160],
                    flush=True,
                )
    for spec, why in executor.failed:
        print(f"not run: {spec.key}: {why}"[:300], file=sys.stderr, flush=True)
    return ran


def load_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


Cell = tuple[str, str, str, str, str]  # (task, ntu, mode, controller, enhance)


def _cell_key(r: dict[str, str]) -> Cell:
    return (r["task"], f"{float(r['ntu']):g}", r["mode"], r["controller"], r["enhance"])


def rates(rows: Sequence[dict[str, str]]) -> dict[Cell, tuple[int, int]]:
    """(task, ntu, mode, controller, enhance) -> (successes, episodes)."""
    out: dict[Cell, list[int]] = defaultdict(lambda: [0, 0])
    for r in rows:
        cell = out[_cell_key(r)]
        cell[0] += r["outcome"] == "success"
        cell[1] += 1
    return {k: (v[0], v[1]) for k, v in out.items()}


def kinds(rows: Sequence[dict[str, str]]) -> dict[Cell, dict[str, int]]:
    """Cell -> how many episodes ended each way (classify)."""
    out: dict[Cell, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for r in rows:
        out[_cell_key(r)][r.get("kind") or classify(r["outcome"], r.get("reason", ""))] += 1
    return out


def figure_name(task: str, ntu: str, mode: str, enhance: str = "on") -> str:
    return f"success_rate_{task}_{ntu}ntu_{mode}" + ("" if enhance == "on" else "_enhance_off")


def figures(rows: Sequence[dict[str, str]]) -> dict[str, tuple[float, str]]:
    """`success_rate_<family>_<ntu>ntu_<dbm|sbm|oracle_perception|oracle_map>[_enhance_off]` (MPC cells)."""
    out: dict[str, tuple[float, str]] = {}
    for (task, ntu, mode, ctrl, enh), (k, n) in sorted(rates(rows).items()):
        if ctrl == "mpc" and n:
            out[figure_name(task, ntu, mode, enh)] = (k / n, "ratio")
    return out


def _cell(k: int, n: int, ends: dict[str, int] | None = None) -> str:
    if not n:
        return "-"
    lo, hi = wilson(k, n)
    text = f"{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] (n={n}"
    if ends:
        extra = [
            f"{ends[x]} {label}" for x, label in (("collision", "coll"), ("timeout", "t/o")) if ends.get(x)
        ]
        text += "; " + ", ".join(extra) if extra else ""
    return text + ")"


def markdown(rows: Sequence[dict[str, str]], command: str) -> str:
    r = rates(rows)
    ends = kinds(rows)
    present = {k[0] for k in r}
    tasks = [t for t in (*FAMILIES, *TASKS) if t in present]
    tasks = list(dict.fromkeys(tasks))
    ntus = sorted({k[1] for k in r}, key=float)
    layouts = sorted({x.get("layout", "fixed") for x in rows})
    links = sorted({x.get("link") or "" for x in rows})
    lines = [
        "# Success rates: simulation, procedural layouts",
        "",
        "Simulation (this repo's physics, camera and link models). DBM/SBM: the embedded rule-based brain",
        "behind the OpenAI-compatible API - not the paper's models or vehicle. oracle_perception / oracle_map:",
        "benchmark-only ceilings (true detections within the measured visibility / the true map) driving the",
        "same cerebellum -> MPC -> simulator loop. Success % with Wilson 95 % intervals; collisions (coll) and",
        "time-outs (t/o) counted apart. MPC and enhancement on unless said otherwise; x0.35 daylight at 18 NTU.",
        f"Layouts: {', '.join(layouts)} (generated: episode i of every cell is seed {SEED0}+i of its family).",
        *(
            [
                f"Link: {', '.join(x or 'the scenario surface windows' for x in links)} (submerged: no surface window,"
                " the plan is asked for and delivered over the underwater link only)."
            ]
            if links != [""]
            else []
        ),
        f"Made by: `{command}`",
        "",
        "## Main table: family x turbidity x brain",
        "",
        "| family | brain | "
        + " | ".join(f"{n} NTU" for n in ntus)
        + " | paper: QUAR-VLA sim | paper: UnderwaterVLA real |",
        "| --- | --- | " + " | ".join("---" for _ in ntus) + " | --- | --- |",
    ]
    for t in tasks:
        for mode in MODES:
            if not any(k[0] == t and k[2] == mode and k[3:] == ("mpc", "on") for k in r):
                continue
            cells = [
                _cell(*r.get((t, n, mode, "mpc", "on"), (0, 0)), ends.get((t, n, mode, "mpc", "on")))
                for n in ntus
            ]
            paper = PAPER_TABLE1.get(t)
            p_sim, p_real = (f"{paper[0]} %", f"{paper[1]} %") if paper and mode == "dbm" else ("", "")
            lines.append(f"| {t} | {mode} | " + " | ".join(cells) + f" | {p_sim} | {p_real} |")
    lines += [
        "",
        "## Enhancement (DBM): on vs off, difference with Newcombe's 95 % interval",
        "",
        "| family | NTU | enhance on | enhance off | on - off |",
        "| --- | --- | --- | --- | --- |",
    ]
    for t in tasks:
        for n in ntus:
            off = r.get((t, n, "dbm", "mpc", "off"))
            if off is None:
                continue
            on = r.get((t, n, "dbm", "mpc", "on"), (0, 0))
            d, lo, hi = newcombe(*on, *off)
            diff = "-" if math.isnan(d) else f"{100 * d:+.0f} pp [{100 * lo:+.0f}, {100 * hi:+.0f}]"
            lines.append(
                f"| {t} | {n} | {_cell(*on)} | {_cell(*off, ends.get((t, n, 'dbm', 'mpc', 'off')))} | {diff} |"
            )
    lines += [
        "",
        "## All families together",
        "",
        "| brain | NTU | success | collisions | time-outs | other failures |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for mode in MODES:
        for enh in ("on", "off"):
            for n in ntus:
                sel = [
                    x
                    for x in rows
                    if x["mode"] == mode
                    and x["enhance"] == enh
                    and f"{float(x['ntu']):g}" == n
                    and x["controller"] == "mpc"
                ]
                if not sel:
                    continue
                k = sum(x["outcome"] == "success" for x in sel)
                cnt: dict[str, int] = defaultdict(int)
                for x in sel:
                    cnt[x.get("kind") or classify(x["outcome"], x.get("reason", ""))] += 1
                other = len(sel) - k - cnt["collision"] - cnt["timeout"]
                label = mode + ("" if enh == "on" else ", enhance off")
                lines.append(
                    f"| {label} | {n} | {_cell(k, len(sel))} | {cnt['collision']} | {cnt['timeout']} | {other} |"
                )
    errors = sum(1 for x in rows if x["outcome"] == "error")
    cpu = sorted(float(x["cpu_s"]) for x in rows if x.get("cpu_s"))
    lines += ["", f"{len(rows)} episodes, {errors} errored (counted as failures)."]
    if cpu:
        lines.append(
            f"CPU per episode: median {cpu[len(cpu) // 2]:.1f} s, max {cpu[-1]:.1f} s (one core each)."
        )
    return "\n".join(lines) + "\n"


def plot(rows: Sequence[dict[str, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = rates(rows)
    present = {k[0] for k in r}
    tasks = list(dict.fromkeys(t for t in (*FAMILIES, *TASKS) if t in present))
    cols = min(4, len(tasks))
    nrows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(3.2 * cols, 2.9 * nrows), sharey=True, squeeze=False)
    styles = {"dbm": "o-", "sbm": "s--", "oracle_perception": "^:", "oracle_map": "v-."}
    for ax, t in zip(axes.flat, tasks, strict=False):
        for mode, style in styles.items():
            pts = sorted(
                (float(k[1]), v)
                for k, v in r.items()
                if k[0] == t and k[2] == mode and k[3:] == ("mpc", "on")
            )
            if not pts:
                continue
            xs = [p[0] for p in pts]
            ys = [100 * v[0] / v[1] for _, v in pts]
            lo = [100 * (v[0] / v[1] - wilson(*v)[0]) for _, v in pts]
            hi = [100 * (wilson(*v)[1] - v[0] / v[1]) for _, v in pts]
            ax.errorbar(xs, ys, yerr=[lo, hi], fmt=style, capsize=3, label=mode)
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("turbidity (NTU)", fontsize=8)
        ax.set_ylim(-5, 105)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(tasks) :]:
        ax.set_visible(False)
    axes[0][0].set_ylabel("success (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla bench success", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=50, help="episodes (layouts) per cell")
    p.add_argument(
        "--tasks",
        default="",
        help="comma-separated task families (default: every generator's) or, with --fixed, of the library's",
    )
    p.add_argument(
        "--ntu", default=",".join(f"{n:g}" for n in TURBIDITY_NTU), help="comma-separated turbidities (NTU)"
    )
    p.add_argument(
        "--brains", default=",".join(BRAINS), help="main-table rows: dbm, oracle_perception, oracle_map"
    )
    p.add_argument("--sbm-ntu", default=",".join(f"{n:g}" for n in SBM_NTU), help="SBM cells ('' for none)")
    p.add_argument(
        "--enhance-off-ntu",
        default=",".join(f"{n:g}" for n in ENHANCE_OFF_NTU),
        help="DBM cells with enhancement off ('' for none)",
    )
    p.add_argument("--no-ablations", action="store_true", help="no SBM and no enhancement-off cells")
    p.add_argument(
        "--link",
        default="",
        metavar="submerged[:PROFILE]",
        help="no surface window: the plan is asked for and delivered over the underwater link only",
    )
    p.add_argument(
        "--fixed", action="store_true", help="the fixed library scenarios instead of generated layouts"
    )
    p.add_argument("--seed0", type=int, default=SEED0, help="first layout seed of every cell")
    p.add_argument(
        "--workers",
        type=int,
        default=len(getattr(os, "sched_getaffinity", lambda _: range(os.cpu_count() or 1))(0)),
        help="episodes run in parallel (default: the cores this process may use)",
    )
    p.add_argument(
        "--out", default="out/bench_success", help="directory for episodes.csv, table.md, plot, layouts/"
    )
    p.add_argument("--summary-only", action="store_true", help="rebuild the table from the CSV")
    ray = p.add_argument_group("Ray (each episode a Ray task; needs the `ray` extra)")
    ray.add_argument(
        "--ray",
        metavar="ADDRESS",
        default="",
        help="local (a cluster in this process, --workers CPUs), "
        "auto (the cluster on this machine), HEAD:6379, or ray://HEAD:10001",
    )
    ray.add_argument("--ray-cpus", type=float, default=1.0, help="CPUs per episode task (default 1)")
    ray.add_argument(
        "--ray-gpus",
        type=float,
        default=0.0,
        help="GPUs per episode task (e.g. 0.25 beside a GPU model server)",
    )
    ray.add_argument(
        "--ray-resource",
        action="append",
        default=[],
        metavar="NAME=AMOUNT",
        help="custom resource per episode task, e.g. model_server=1 (repeatable)",
    )
    ray.add_argument("--ray-retries", type=int, default=3, help="re-runs of a task whose worker or node died")
    ray.add_argument(
        "--ray-working-dir",
        default="",
        help="ship this directory to the workers (runtime_env "
        "working_dir) instead of having the project installed on every node",
    )
    args = p.parse_args(argv)
    known = TASKS if args.fixed else FAMILIES
    tasks = [t for t in args.tasks.split(",") if t] or list(known)
    bad = [t for t in tasks if t not in known]
    brains = [b for b in args.brains.split(",") if b]
    bad_brain = [b for b in brains if b not in MODES]
    if bad or bad_brain:
        what = (
            f"task {bad[0]!r}; tasks: {', '.join(known)}"
            if bad
            else f"brain {bad_brain[0]!r}; brains: {', '.join(MODES)}"
        )
        print(f"unknown {what}", file=sys.stderr)
        return 2
    if args.fixed and any(b in ORACLES for b in brains):
        print("the oracles run on generated layouts only; leave them out with --fixed", file=sys.stderr)
        return 2
    try:
        ntus, sbm, off = _floats(args.ntu), _floats(args.sbm_ntu), _floats(args.enhance_off_ntu)
    except ValueError as e:
        print(f"bad NTU list: {e}", file=sys.stderr)
        return 2
    if args.link.partition(":")[0] not in ("", "submerged"):
        print(f"--link {args.link!r}: 'submerged' or 'submerged:<profile>'", file=sys.stderr)
        return 2
    out = Path(args.out)
    csv_path = out / "episodes.csv"
    not_run = 0
    if not args.summary_only:
        from services.mission.ray_backend import RayUnavailable  # imports no Ray itself

        try:
            executor = _executor(args)
        except (ValueError, RayUnavailable) as e:
            print(f"uvla bench success: {e}", file=sys.stderr)
            return 2
        specs = matrix(
            args.episodes,
            tasks,
            ntus,
            brains,
            [] if args.no_ablations else sbm,
            [] if args.no_ablations else off,
            args.seed0,
            "fixed" if args.fixed else "generated",
            link=args.link,
        )
        t0 = time.perf_counter()
        try:
            ran = run_matrix(specs, csv_path, args.workers, executor=executor)
        except RayUnavailable as e:  # no cluster at the address
            print(f"uvla bench success: {e}", file=sys.stderr)
            return 2
        not_run = len(executor.failed)
        print(
            f"{ran} episodes in {time.perf_counter() - t0:.0f} s ({len(specs) - ran - not_run} already done"
            + (f", {not_run} not run: run the same command again to resume" if not_run else "")
            + ")"
        )
    if not csv_path.exists():
        print(f"no episodes yet: {csv_path}", file=sys.stderr)
        return 2
    rows = load_rows(csv_path)
    command = "uvla bench success " + " ".join(argv if argv is not None else sys.argv[1:])
    (out / "table.md").write_text(markdown(rows, command.strip()))
    plot(rows, out / "success_vs_turbidity.png")
    print((out / "table.md").read_text())
    return 1 if not_run else 0


def _executor(args: argparse.Namespace) -> Executor:
    """The local pool, or with --ray the Ray executor (services/mission/ray_backend.py)."""
    if not args.ray:
        return LocalPool(args.workers)
    from services.mission.ray_backend import RayOptions, RayPool, import_ray, parse_resources

    import_ray()  # not installed: a clear error now, before anything runs
    return RayPool(
        RayOptions(
            address=args.ray,
            num_cpus=args.ray_cpus,
            num_gpus=args.ray_gpus,
            resources=parse_resources(args.ray_resource),
            max_retries=args.ray_retries,
            working_dir=args.ray_working_dir,
            local_cpus=args.workers if args.ray == "local" else 0,
        )
    )
