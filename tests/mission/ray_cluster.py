"""A real Ray cluster on this machine for the tests: a head and worker nodes, each its own
`ray start --block` process group (raylet, its workers and, on the head, the GCS), stopped or
killed by group so no Ray process outlives a test. Token authentication (Ray's default) with a
fresh token in a temporary file; the GCS on a free port."""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from tests.support import free_port

RAY_START_TIMEOUT_S = 90.0


def ray_exe() -> str | None:
    """The `ray` command of this interpreter's environment, if Ray is installed there."""
    exe = Path(sys.executable).with_name("ray")
    return str(exe) if exe.exists() else shutil.which("ray")


def _processes() -> dict[int, tuple[int, str]]:
    """pid -> (parent pid, first word of the command line) of every process we can read."""
    out = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmd = (entry / "cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        out[int(entry.name)] = (ppid, cmd)
    return out


def descendants(pid: int) -> list[int]:
    """Every process below `pid` (Ray's workers leave the raylet's process group, not its tree)."""
    procs = _processes()
    children: dict[int, list[int]] = {}
    for p, (ppid, _) in procs.items():
        children.setdefault(ppid, []).append(p)
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _kill(pids: list[int], sig: int) -> None:
    for p in pids:
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass


@dataclass
class Node:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def kill(self) -> None:
        """SIGKILL to the whole node (its raylet, its workers, its ray start): a machine that dies."""
        _kill([*descendants(self.proc.pid), self.proc.pid], signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout_s: float = 10.0) -> None:
        tree = descendants(self.proc.pid)
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)  # `ray start --block` stops its processes on SIGTERM
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        _kill(tree, signal.SIGKILL)  # whatever of the node outlived its `ray start`

    def task_pids(self, title: str) -> list[int]:
        """This node's processes whose Ray process title starts with `title` (a worker running that task)."""
        procs = _processes()
        return [p for p in descendants(self.proc.pid) if procs.get(p, (0, ""))[1].startswith(title)]


@dataclass
class RayCluster:
    root: Path
    port: int
    env: dict[str, str]
    nodes: list[Node] = field(default_factory=list)

    @property
    def address(self) -> str:
        return f"127.0.0.1:{self.port}"

    @classmethod
    def start(cls, head_cpus: int = 1) -> RayCluster:
        exe = ray_exe()
        assert exe, "ray is not installed"
        # Short: Ray's unix sockets live under it (108 bytes at most for a socket path).
        root = Path(tempfile.mkdtemp(prefix="uvray", dir="/tmp"))
        token = root / "token"
        token.write_text(secrets.token_hex(32))
        token.chmod(0o600)
        env = {
            **os.environ,
            "RAY_AUTH_TOKEN_PATH": str(token),
            "RAY_USAGE_STATS_ENABLED": "0",
            # A dead node is noticed within a few seconds, not the default's half a minute.
            "RAY_health_check_period_ms": "1000",
            "RAY_health_check_failure_threshold": "3",
            "RAY_health_check_timeout_ms": "1000",
        }
        cluster = cls(root=root, port=free_port(), env=env)
        try:
            cluster._node(
                "head",
                [
                    "--head",
                    f"--port={cluster.port}",
                    f"--num-cpus={head_cpus}",
                    "--include-dashboard=false",
                    f"--temp-dir={root / 'tmp'}",
                ],
            )
            cluster.wait_cpus(head_cpus)
        except BaseException:
            cluster.stop()
            raise
        return cluster

    def _node(self, name: str, args: list[str]) -> Node:
        exe = ray_exe()
        assert exe
        log = self.root / f"{name}.log"
        with log.open("wb") as fh:
            proc = subprocess.Popen(
                [exe, "start", "--block", "--disable-usage-stats", *args],
                env=self.env,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        node = Node(name, proc, log)
        self.nodes.append(node)
        return node

    def add_worker(self, name: str, cpus: int = 1, resources: str = "") -> Node:
        args = [f"--address={self.address}", f"--num-cpus={cpus}"]
        if resources:
            args.append(f"--resources={resources}")
        return self._node(name, args)

    def cpus(self) -> float:
        """CPUs of the live nodes, as the GCS sees them (`ray status` would need the dashboard)."""
        code = (
            f"import ray; ray.init(address={self.address!r}, log_to_driver=False, configure_logging=False);"
            "print(sum(n['Resources'].get('CPU', 0) for n in ray.nodes() if n['Alive']))"
        )
        out = subprocess.run(
            [sys.executable, "-c", code], env=self.env, capture_output=True, text=True, timeout=60
        )
        try:
            return float(out.stdout.strip().splitlines()[-1])
        except (ValueError, IndexError):
            return -1.0

    def wait_cpus(self, n: float, timeout_s: float = RAY_START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for node in self.nodes:
                if node.proc.poll() is not None:
                    raise RuntimeError(
                        f"ray node {node.name} exited:\n{node.log.read_text(errors='replace')[-3000:]}"
                    )
            if self.cpus() >= n:
                return
            time.sleep(0.5)
        raise RuntimeError(f"the Ray cluster did not reach {n} CPUs within {timeout_s:.0f} s")

    def stop(self) -> None:
        for node in reversed(self.nodes):  # workers first, the head (GCS) last
            node.stop()
        shutil.rmtree(self.root, ignore_errors=True)
