"""`uvla bench success --ray`: the sweep's episodes as tasks on a real Ray cluster on this machine
(a head and worker nodes, each its own `ray start` process tree; tests/mission/ray_cluster.py).

The cluster's rows equal the local pool's row for row (every column but the timings); a worker
node killed while it runs an episode loses none (Ray runs the task again elsewhere); a driver
killed mid-sweep leaves a CSV that the next run completes without repeating a finished episode; a
task that asks for a custom resource runs only where a node offers it."""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.mission.benchmark import main as bench_main
from tests.mission.ray_cluster import RayCluster
from tests.support import REPO

pytest.importorskip(
    "ray", reason="Ray is not installed: it comes with the dev extra (pip install -e '.[dev]')"
)
pytestmark = pytest.mark.integration

# Four short episodes (1-4 s of CPU each): one cell, generated letter layouts 1000..1003, map oracle.
SWEEP = ["--episodes", "4", "--tasks", "letter", "--ntu", "0.5", "--brains", "oracle_map", "--no-ablations"]
TIMING = {"wall_s", "cpu_s"}  # the only columns that may differ between runs of the same episodes
TASK_TITLE = "ray::run_episode_task"  # Ray's process title of a worker running an episode
SWEEP_TIMEOUT_S = 240.0


def uvla_bench(out: Path, *extra: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from services.cli import main; raise SystemExit(main())",
            "bench",
            "success",
            *SWEEP,
            "--out",
            str(out),
            *extra,
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def finish(proc: subprocess.Popen[str], timeout_s: float = SWEEP_TIMEOUT_S) -> str:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError(f"the sweep did not end within {timeout_s:.0f} s:\n{out[-4000:]}") from None
    return out


def rows(out: Path) -> list[dict[str, str]]:
    with open(out / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def by_key(out: Path) -> dict[str, dict[str, str]]:
    """Each episode's row without its timings; the layout file by name (each sweep writes its own)."""
    got = rows(out)
    keys = [r["key"] for r in got]
    assert len(keys) == len(set(keys)), f"an episode was recorded twice: {sorted(keys)}"
    return {
        r["key"]: {k: (Path(v).name if k == "scenario" else v) for k, v in r.items() if k not in TIMING}
        for r in got
    }


def wait_for(cond: object, what: str, timeout_s: float, proc: subprocess.Popen[str] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():  # type: ignore[operator]
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the sweep ended before {what}:\n{proc.communicate()[0][-3000:]}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)


@pytest.fixture(scope="module")
def cluster() -> Iterator[RayCluster]:
    """Head (1 CPU) + one worker (1 CPU, and the custom resource `model_server`)."""
    c = RayCluster.start(head_cpus=1)
    try:
        c.add_worker("gpu_host", cpus=1, resources='{"model_server": 1}')
        c.wait_cpus(2)
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def local_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same sweep on the local pool: the reference."""
    out = tmp_path_factory.mktemp("local")
    text = finish(uvla_bench(out, "--workers", "2"))
    got = by_key(out)
    assert len(got) == 4 and all(r["outcome"] != "error" for r in got.values()), text[-3000:]
    return out


@pytest.fixture(scope="module")
def local_rows(local_out: Path) -> dict[str, dict[str, str]]:
    return by_key(local_out)


def test_the_cluster_gives_the_local_rows_row_for_row(
    cluster: RayCluster, local_out: Path, tmp_path: Path
) -> None:
    proc = uvla_bench(tmp_path, "--ray", cluster.address, env=cluster.env)
    text = finish(proc)
    assert proc.returncode == 0, text[-3000:]
    assert by_key(tmp_path) == by_key(local_out)
    # The same table and plot as a local sweep (the command line and CPU times aside).
    local_table = (local_out / "table.md").read_text()
    strip = lambda t: [ln for ln in t.splitlines() if not ln.startswith(("Made by", "CPU per episode"))]  # noqa: E731
    assert strip((tmp_path / "table.md").read_text()) == strip(local_table)
    assert (tmp_path / "success_vs_turbidity.png").stat().st_size > 1000


def test_a_worker_node_killed_mid_episode_loses_no_episode(
    cluster: RayCluster, local_rows: dict, tmp_path: Path
) -> None:
    victim = cluster.add_worker("victim", cpus=1)
    cluster.wait_cpus(3)
    proc = uvla_bench(tmp_path, "--ray", cluster.address, env=cluster.env)
    try:
        wait_for(lambda: victim.task_pids(TASK_TITLE), "an episode running on the victim node", 120, proc)
        victim.kill()  # raylet, its workers (the running episode among them), everything of that node
        done_then = len(rows(tmp_path)) if (tmp_path / "episodes.csv").exists() else 0
        text = finish(proc)
    finally:
        victim.kill()
        if proc.poll() is None:
            proc.kill()
    assert done_then < 4, "the sweep was over before the node died: nothing was shown"
    assert proc.returncode == 0, text[-3000:]
    assert by_key(tmp_path) == local_rows, text[-3000:]


def test_an_interrupted_sweep_resumes_without_repeating_an_episode(
    cluster: RayCluster, local_rows: dict, tmp_path: Path
) -> None:
    first = uvla_bench(tmp_path, "--ray", cluster.address, env=cluster.env)
    try:
        wait_for(
            lambda: (tmp_path / "episodes.csv").exists() and len(rows(tmp_path)) >= 1,
            "a first finished episode",
            120,
            first,
        )
        first.send_signal(signal.SIGKILL)  # the driver dies: its tasks on the cluster go with it
        first.communicate(timeout=30)
    finally:
        if first.poll() is None:
            first.kill()
    before = rows(tmp_path)
    assert 1 <= len(before) < 4, f"{len(before)} episodes were done when the driver was killed"
    second = uvla_bench(tmp_path, "--ray", cluster.address, env=cluster.env)
    text = finish(second)
    assert second.returncode == 0, text[-3000:]
    assert f"{4 - len(before)} episodes in" in text and f"({len(before)} already done)" in text, text[-2000:]
    assert by_key(tmp_path) == local_rows
    assert [r["key"] for r in rows(tmp_path)][: len(before)] == [r["key"] for r in before]  # kept, not re-run


def test_a_task_asking_for_a_custom_resource_runs_only_where_a_node_offers_it(
    cluster: RayCluster, local_rows: dict, tmp_path: Path
) -> None:
    gpu_host = next(n for n in cluster.nodes if n.name == "gpu_host")
    others = [n for n in cluster.nodes if n is not gpu_host and n.proc.poll() is None]
    proc = uvla_bench(
        tmp_path,
        "--ray",
        cluster.address,
        "--ray-resource",
        "model_server=1",
        "--episodes",
        "2",
        env=cluster.env,
    )  # two episodes, one after the other on the one node that offers it
    seen: set[str] = set()
    while proc.poll() is None:
        for node in (gpu_host, *others):
            if node.task_pids(TASK_TITLE):
                seen.add(node.name)
        time.sleep(0.05)
    text = finish(proc)
    assert proc.returncode == 0, text[-3000:]
    assert seen == {"gpu_host"}, f"episodes ran on {seen}"
    got = by_key(tmp_path)
    assert len(got) == 2 and got == {k: local_rows[k] for k in got}


def test_a_resource_no_node_offers_is_a_clear_error_not_a_hang(cluster: RayCluster, tmp_path: Path) -> None:
    proc = uvla_bench(tmp_path, "--ray", cluster.address, "--ray-gpus", "1", env=cluster.env)
    text = finish(proc, 120)
    assert proc.returncode == 2, text[-2000:]
    assert "no node of the Ray cluster offers" in text and "GPU=1" in text, text[-2000:]


def test_bad_ray_options_are_errors_that_name_the_flag(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    for extra, needle in (
        (["--ray-resource", "model_server=lots"], "--ray-resource"),
        (["--ray-cpus", "0"], "--ray-cpus"),
        (["--ray-retries", "-1"], "--ray-retries"),
        (["--ray-working-dir", str(tmp_path / "nowhere")], "--ray-working-dir"),
    ):
        assert bench_main([*SWEEP, "--out", str(tmp_path), "--ray", "local", *extra]) == 2
        assert needle in capsys.readouterr().err
    assert not (tmp_path / "episodes.csv").exists()
