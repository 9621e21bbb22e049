"""The benchmark's episodes as Ray tasks: `uvla bench success --ray ADDRESS`.

Each episode is one task running the same function as the local pool (`benchmark._run_one`: an
in-process episode, its CSV row back), so a sweep on a cluster gives the rows a local one gives.
A task asks for `num_cpus` (an episode is one core), optionally `num_gpus` and custom resources
(`model_server=1` lands it on a node started with `--resources='{"model_server": 1}'`, i.e. beside a
GPU model server). A task whose worker or node dies is retried by Ray (`max_retries`, system
failures only: an episode's own error is already a row); one that still fails is left out of the
CSV and listed, so running the sweep again runs it (the resume path).

Ray is an optional dependency (`pip install 'underwater-vla[ray]'`); without it `--ray` is a clear
error, and nothing else imports this module's Ray side.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from services.mission.benchmark import EpisodeSpec, _run_one

INSTALL_HINT = "pip install 'underwater-vla[ray]' (or: pip install 'ray>=2.40')"
# What a runtime_env working_dir must not upload: environments, outputs, recordings, VCS data.
WORKING_DIR_EXCLUDES = (
    ".venv",
    ".git",
    "out",
    "reports",
    "**/__pycache__",
    ".mypy_cache",
    ".ruff_cache",
    ".pytest_cache",
    "*.mcap",
    "bench/success_*",
    "deploy/secrets",
)


class RayUnavailable(RuntimeError):
    """Ray is not installed, or the cluster cannot be reached; the message says which and what to do."""


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise RayUnavailable(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


@dataclasses.dataclass(frozen=True, kw_only=True)
class RayOptions:
    """Where and with what each episode task runs."""

    address: str = (
        "local"  # local: a cluster in this process; auto: the one on this machine; HOST:PORT; ray://HOST:PORT
    )
    num_cpus: float = 1.0  # per episode (the in-process episode is single-threaded)
    num_gpus: float = 0.0  # per episode: > 0 with a real model served on the same node
    resources: Mapping[str, float] = dataclasses.field(
        default_factory=dict
    )  # custom, e.g. {"model_server": 1}
    max_retries: int = 3  # re-runs of a task whose worker or node died
    working_dir: str = (
        ""  # ship this directory to the workers (runtime_env); "": they have the project installed
    )
    local_cpus: int = 0  # address "local": the CPUs of the local cluster (0: every CPU)

    def __post_init__(self) -> None:
        if not self.address:
            raise ValueError("--ray: give an address (local, auto, HOST:PORT or ray://HOST:PORT)")
        if self.num_cpus < 0 or self.num_gpus < 0 or any(v <= 0 for v in self.resources.values()):
            raise ValueError("--ray-cpus/--ray-gpus must be >= 0 and every --ray-resource amount > 0")
        if self.num_cpus == 0 and self.num_gpus == 0 and not self.resources:
            raise ValueError(
                "an episode task must ask for some resource (--ray-cpus > 0): else Ray starts them all at once"
            )
        if self.max_retries < 0:
            raise ValueError("--ray-retries must be >= 0")
        if self.working_dir and not Path(self.working_dir).is_dir():
            raise ValueError(f"--ray-working-dir: not a directory: {self.working_dir}")

    def task_options(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "num_cpus": self.num_cpus,
            "max_retries": self.max_retries,
            "retry_exceptions": False,
        }
        if self.num_gpus:
            out["num_gpus"] = self.num_gpus
        if self.resources:
            out["resources"] = dict(self.resources)
        return out

    def init_kwargs(self) -> dict[str, Any]:
        out: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
        if self.working_dir:
            out["runtime_env"] = {
                "working_dir": str(Path(self.working_dir).resolve()),
                "excludes": list(WORKING_DIR_EXCLUDES),
            }
        if self.address == "local":
            out["include_dashboard"] = False
            if self.local_cpus:
                out["num_cpus"] = self.local_cpus
        else:
            out["address"] = self.address
        return out


def parse_resources(items: Sequence[str]) -> dict[str, float]:
    """["model_server=1", "vram_gb=24"] -> {"model_server": 1.0, "vram_gb": 24.0}."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, amount = item.partition("=")
        try:
            value = float(amount) if sep else 1.0
        except ValueError:
            raise ValueError(f"--ray-resource expects NAME=AMOUNT, got {item!r}") from None
        if not name.strip() or name.strip().upper() in ("CPU", "GPU"):
            raise ValueError(
                f"--ray-resource {item!r}: a custom resource name (CPUs and GPUs have their own flags)"
            )
        out[name.strip()] = value
    return out


def run_episode_task(spec: EpisodeSpec, layout_dir: str) -> dict[str, object]:
    """The task body: the local workers' episode function, on whichever node Ray picked."""
    return _run_one(spec, Path(layout_dir))


class RayPool:
    """The benchmark's executor on a Ray cluster (benchmark.Executor)."""

    def __init__(self, options: RayOptions) -> None:
        self.options = options
        self.failed: list[tuple[EpisodeSpec, str]] = []
        self.cluster_cpus = 0.0  # what the cluster offered when the sweep started
        self.init_s = 0.0  # ray.init: starting the local cluster, or joining the remote one

    def run(self, specs: Sequence[EpisodeSpec], layout_dir: Path) -> Iterator[dict[str, object]]:
        ray = import_ray()
        from ray.exceptions import RayError

        t0 = time.perf_counter()
        try:
            ray.init(**self.options.init_kwargs())
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise RayUnavailable(f"cannot reach the Ray cluster at {self.options.address!r}: {e}") from None
        self.init_s = time.perf_counter() - t0
        try:
            self.cluster_cpus = float(ray.cluster_resources().get("CPU", 0.0))
            self._check_feasible(ray.nodes())
            task = ray.remote(run_episode_task).options(**self.options.task_options())
            pending = {task.remote(spec, str(layout_dir)): spec for spec in specs}
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    spec = pending.pop(ref)
                    try:
                        row: dict[str, object] = ray.get(ref)
                    except RayError as e:  # retries spent: not an outcome of the episode, so no row
                        self.failed.append(
                            (spec, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
                        )
                        continue
                    yield row
        finally:
            ray.shutdown()

    def _check_feasible(self, nodes: Sequence[Mapping[str, Any]]) -> None:
        """Some live node must offer all of one task's resources, or Ray would queue the tasks forever."""
        o = self.options
        need = {"CPU": o.num_cpus, "GPU": o.num_gpus, **o.resources}
        need = {k: v for k, v in need.items() if v > 0}
        alive = [n.get("Resources", {}) for n in nodes if n.get("Alive")]
        if not any(all(res.get(k, 0.0) >= v for k, v in need.items()) for res in alive):
            offered = (
                "; ".join(
                    ", ".join(f"{k}={v:g}" for k, v in sorted(res.items()) if not k.startswith("node:"))
                    for res in alive
                )
                or "no live node"
            )
            raise RayUnavailable(
                f"no node of the Ray cluster offers what one episode asks for "
                f"({', '.join(f'{k}={v:g}' for k, v in need.items())}); the nodes offer: {offered}. "
                "Start a node with them, e.g. ray start --address=HEAD:6379 --num-gpus=1 "
                "--resources='{\"model_server\": 1}'"
            )
