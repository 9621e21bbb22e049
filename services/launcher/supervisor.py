"""`uvla up`: the router and the stack's services as supervised local processes (no Docker).

Each child is a fresh interpreter (`python -m <module>`, spawned, never forked: Zenoh is not
fork-safe). A service is ready when its liveliness token appears. A child that dies is restarted
with exponential backoff and the launcher says so. Ctrl-C / SIGTERM stops the services in reverse
start order (SIGINT, then SIGKILL after a grace period), then the router, and exits 0.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

from services.launcher.stack import REPO, ServiceSpec, Stack, StackError
from shared.bus import ZenohBus
from shared.config import BusConfig, ConfigError, layered, named_env_vars
from shared.keys import health_wildcard, parse_health_key
from shared.text import printable

RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
# What every child gets from the launcher's environment: what a Python process needs to run. Nothing
# else passes unless the service needs it (see child_env): a compromised or buggy service must not
# find the other services' settings or anybody's API key in its environment.
BASE_ENV = (
    "PATH",
    "HOME",
    "USER",
    "LOGNAME",
    "LANG",
    "LANGUAGE",
    "TZ",
    "TMPDIR",
    "TERM",
    "VIRTUAL_ENV",
    "PYTHONPATH",
    "PYTHONHASHSEED",
    "PYTHONDONTWRITEBYTECODE",
    "RUST_LOG",
    "RUST_BACKTRACE",
)


def child_env(
    service: str,
    config_file: Path | None,
    sets: list[str],
    environ: Mapping[str, str],
    extra: tuple[str, ...] = (),
) -> dict[str, str]:
    """The environment of one service: BASE_ENV and LC_*, its own UVLA_<SERVICE>__* settings, the
    variables it declares in the stack file (`extra`), and those its resolved config names for a
    secret (`*_env`, e.g. `vlm.api_key_env`: the API key goes to the brain that uses it alone)."""
    own = f"UVLA_{service.upper()}__"
    names = set(BASE_ENV) | set(extra)
    try:
        names |= named_env_vars(layered(service, file=config_file, env=environ, overrides=sets))
    except ConfigError:
        pass  # the service reports its own configuration error (exit 2)
    return {k: v for k, v in environ.items() if k in names or k.startswith(("LC_", own))}


def process_cpu_s(pid: int) -> float | None:
    """utime + stime of a process in seconds (its threads included), None if it cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) ": state is field 3
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclasses.dataclass(kw_only=True)
class LaunchOptions:
    vehicle_id: str = "auv0"
    key_prefix: str = ""
    router: bool = True  # start our own router; else connect to `connect`
    router_listen: str = ""  # overrides the stack's; "tcp/127.0.0.1:0" picks a free port
    connect: str = ""
    overrides: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # service -> ["k=v", ...]
    ready_timeout_s: float = 60.0
    stop_grace_s: float = 10.0
    max_restarts: int = 20
    log_format: str = "pretty"  # pretty | json | quiet
    prometheus_targets: str = ""  # write a Prometheus file_sd JSON of every service's metrics port
    env: dict[str, str] = dataclasses.field(default_factory=dict)  # added to every child's environment


@dataclasses.dataclass(kw_only=True)
class Child:
    name: str
    argv: list[str]
    health: str
    env: dict[str, str] = dataclasses.field(default_factory=dict)  # from the launcher's; see child_env
    metrics_port: int | None = None
    proc: subprocess.Popen[bytes] | None = None
    restarts: int = 0
    restart_at: float | None = None
    started_at: float = 0.0
    failed: bool = False
    reader: threading.Thread | None = None


class Printer:
    """Prefixes and prints child output; JSON log lines are shown compactly in pretty mode."""

    def __init__(self, fmt: str, out: IO[str]) -> None:
        self.fmt = fmt
        self.out = out
        self.lock = threading.Lock()
        self.width = 12

    def say(self, text: str) -> None:
        self._emit("launcher", text)

    def child_line(self, name: str, raw: bytes) -> None:
        if self.fmt == "quiet":
            return
        line = raw.decode(errors="replace").rstrip()
        if not line:
            return
        if self.fmt == "pretty" and line.startswith("{"):
            try:
                rec = json.loads(line)
            except ValueError:
                pass
            else:
                extras = " ".join(
                    f"{k}={v}"
                    for k, v in rec.items()
                    if k not in ("ts", "level", "service", "logger", "msg", "config")
                )
                lvl = rec.get("level", "")
                line = f"{'' if lvl == 'INFO' else lvl + ' '}{rec.get('msg', '')}{' ' + extras if extras else ''}"
        self._emit(name, line)

    def _emit(self, name: str, text: str) -> None:
        text = printable(text)  # a child's line may carry ESC/BEL/bidi bytes (a mission, a model's words)
        with self.lock:
            self.out.write(f"{name:>{self.width}} | {text}\n")
            self.out.flush()


class Launcher:
    """Starts, watches and stops the local stack."""

    def __init__(self, stack: Stack, opts: LaunchOptions, out: IO[str] | None = None) -> None:
        self.stack = stack
        self.opts = opts
        self.printer = Printer(opts.log_format, out or sys.stdout)
        self.router: Child | None = None
        self.children: dict[str, Child] = {}
        self.alive: set[str] = set()
        self._alive_cond = threading.Condition()
        self.bus: ZenohBus | None = None
        self.endpoint = ""
        self.stopping = False
        self.on_event: Callable[[str, str], None] | None = None  # (event, service), for the mission runner

    # -- start
    def start(self) -> None:
        listen = self.opts.router_listen or self.stack.router_listen
        if self.opts.router:
            if listen.endswith(":0"):
                listen = f"{listen.rsplit(':', 1)[0]}:{free_port()}"
            self.endpoint = listen
            self.router = Child(
                name="router",
                argv=[
                    sys.executable,
                    "-m",
                    "services.router",
                    "--listen",
                    listen,
                    *(["--raise-priority"] if self.stack.router_raise_priority else []),
                ],
                health="",
                env=child_env("router", None, [], os.environ),
            )
            self._spawn(self.router)
            self._wait_router_ready()
        else:
            self.endpoint = self.opts.connect or listen
        cfg = BusConfig(
            connect=(self.endpoint,), vehicle_id=self.opts.vehicle_id, key_prefix=self.opts.key_prefix
        )
        self.bus = ZenohBus.open(cfg)
        self.bus.on_liveliness(health_wildcard(self.opts.key_prefix), self._on_token)
        for layer in self.stack.start_order():
            for spec in layer:
                child = self._make_child(spec)
                self.children[spec.name] = child
                self._spawn(child)
            self._wait_ready([s.health_name for s in layer])
        self._write_targets()
        self.printer.say(f"stack ready: {', '.join(self.children)} (router {self.endpoint})")

    def _make_child(self, spec: ServiceSpec) -> Child:
        argv = [sys.executable, "-m", spec.module]
        path = spec.config_path()
        if path is not None:
            if not path.exists():
                raise StackError(f"services.{spec.name}.config: file not found: {path}")
            argv += ["--config", str(path)]
        argv += list(spec.args)
        port = free_port() if spec.metrics else None
        sets = [
            f'bus.connect=["{self.endpoint}"]',
            f'bus.vehicle_id="{self.opts.vehicle_id}"',
            f'bus.key_prefix="{self.opts.key_prefix}"',
            "watch_parent=true",
        ]
        if port is not None:
            sets.append(f"metrics_port={port}")
        sets += self.opts.overrides.get(spec.name, [])
        for s in sets:
            argv += ["--set", s]
        env = child_env(spec.name, path, sets, os.environ, spec.env)
        return Child(name=spec.name, argv=argv, health=spec.health_name, metrics_port=port, env=env)

    def _spawn(self, child: Child) -> None:
        env = {**child.env, **self.opts.env, "PYTHONUNBUFFERED": "1"}
        child.proc = subprocess.Popen(
            child.argv,
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        child.started_at = time.monotonic()
        child.reader = threading.Thread(
            target=self._pump, args=(child, child.proc), daemon=True, name=f"log-{child.name}"
        )
        child.reader.start()
        if child is not self.router:
            self.printer.say(f"{child.name} started (pid {child.proc.pid})")

    def _pump(self, child: Child, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None
        with proc.stdout:  # closed when the child's output ends (it exited)
            for raw in iter(proc.stdout.readline, b""):
                if child is self.router and b"ROUTER_READY" in raw:
                    with self._alive_cond:
                        self.alive.add("@router")
                        self._alive_cond.notify_all()
                self.printer.child_line(child.name, raw)

    def _wait_router_ready(self) -> None:
        deadline = time.monotonic() + self.opts.ready_timeout_s
        with self._alive_cond:
            while "@router" not in self.alive:
                assert self.router is not None and self.router.proc is not None
                if self.router.proc.poll() is not None:
                    raise RuntimeError(f"router exited with code {self.router.proc.returncode}")
                if time.monotonic() > deadline:
                    raise RuntimeError("router did not become ready")
                self._alive_cond.wait(0.1)

    def _on_token(self, key: str, alive: bool) -> None:
        try:
            vehicle, service = parse_health_key(key)
        except ValueError:
            return
        if vehicle != self.opts.vehicle_id:
            return
        with self._alive_cond:
            (self.alive.add if alive else self.alive.discard)(service)
            self._alive_cond.notify_all()
        if not self.stopping:
            self.printer.say(f"{service} {'ready' if alive else 'health token lost'}")
        if self.on_event:
            self.on_event("up" if alive else "down", service)

    def _wait_ready(self, names: list[str]) -> None:
        deadline = time.monotonic() + self.opts.ready_timeout_s
        with self._alive_cond:
            while not set(names) <= self.alive:
                for c in self.children.values():
                    if c.health in names and c.proc is not None and c.proc.poll() is not None:
                        raise RuntimeError(
                            f"{c.name} exited with code {c.proc.returncode} before it was ready"
                        )
                if time.monotonic() > deadline:
                    missing = sorted(set(names) - self.alive)
                    raise RuntimeError(
                        f"not ready within {self.opts.ready_timeout_s:.0f} s: {', '.join(missing)}"
                    )
                self._alive_cond.wait(0.1)

    def _write_targets(self) -> None:
        if not self.opts.prometheus_targets:
            return
        targets = [
            {
                "targets": [f"127.0.0.1:{c.metrics_port}"],
                "labels": {"service": c.name, "vehicle": self.opts.vehicle_id},
            }
            for c in self.children.values()
            if c.metrics_port
        ]
        Path(self.opts.prometheus_targets).write_text(json.dumps(targets, indent=2))

    # -- supervise
    def supervise_once(self) -> None:
        """Restart children that died (with backoff). Call periodically."""
        now = time.monotonic()
        for child in [*([self.router] if self.router else []), *self.children.values()]:
            if child.failed or child.proc is None:
                continue
            if child.restart_at is not None:
                if now >= child.restart_at:
                    child.restart_at = None
                    self.printer.say(f"restarting {child.name} (restart {child.restarts})")
                    self._spawn(child)
                    if self.on_event:
                        self.on_event("restart", child.name)
                continue
            code = child.proc.poll()
            if code is None:
                continue
            if child.restarts >= self.opts.max_restarts:
                child.failed = True
                self.printer.say(
                    f"{child.name} exited with code {code}; gave up after {child.restarts} restarts"
                )
                continue
            # A child that ran a while is healthy again: its backoff starts over.
            if now - child.started_at > 30:
                child.restarts = 0
            delay = RESTART_BACKOFF_S[min(child.restarts, len(RESTART_BACKOFF_S) - 1)]
            child.restarts += 1
            child.restart_at = now + delay
            self.printer.say(f"{child.name} exited with code {code}; restarting in {delay:.1f} s")
            if self.on_event:
                self.on_event("exit", child.name)

    def run_until(self, stop: threading.Event) -> None:
        while not stop.wait(0.1):
            self.supervise_once()

    # -- stop
    def stop(self) -> None:
        self.stopping = True
        order = [c for layer in self.stack.start_order() for c in layer]
        children = [self.children[s.name] for s in reversed(order) if s.name in self.children]
        for c in children:
            if c.proc is not None and c.proc.poll() is None:
                c.proc.send_signal(signal.SIGINT)
        self._reap(children)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        if self.router is not None and self.router.proc is not None:
            if self.router.proc.poll() is None:
                self.router.proc.send_signal(signal.SIGINT)
            self._reap([self.router])
        for c in [*children, *([self.router] if self.router else [])]:
            if c.reader is not None:
                c.reader.join(timeout=2)
        self.printer.say("stopped")

    def _reap(self, children: list[Child]) -> None:
        deadline = time.monotonic() + self.opts.stop_grace_s
        for c in children:
            if c.proc is None:
                continue
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.printer.say(f"{c.name} did not stop within {self.opts.stop_grace_s:.0f} s; killing it")
                c.proc.kill()
                c.proc.wait(5)
            if c.proc.returncode not in (0, None) and not c.failed:
                self.printer.say(f"{c.name} exited with code {c.proc.returncode}")

    def cpu_seconds(self) -> dict[str, float]:
        """CPU time (user + system) each running child has used so far, from /proc (Linux; {} elsewhere)."""
        out = {}
        for name, pid in self.pids().items():
            t = process_cpu_s(pid)
            if t is not None:
                out[name] = t
        return out

    def pids(self) -> dict[str, int]:
        out = {c.name: c.proc.pid for c in self.children.values() if c.proc is not None}
        if self.router is not None and self.router.proc is not None:
            out["router"] = self.router.proc.pid
        return out
