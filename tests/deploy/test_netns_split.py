"""Vehicle and shore as separate hosts: the split deployment in two network namespaces joined by a
veth pair (Debian's iproute2, as root), each router on its own address, a real cable to cut.

The vehicle's namespace runs its router (deploy/zenoh/vehicle.json5: TLS, per-identity access
control) and the vehicle's services with their deploy/vehicle/config files and make_certs.sh
bundles; the shore's namespace its router (deploy/zenoh/shore.json5), the brain gateway and its
model server. The only IP path between them is the veth pair, and the link emulator (on the
vehicle) the only bus path. A mission goes out from the shore operator, crosses the pair, a plan
request comes up and the plan goes down. Then the cable is cut mid-mission (link down) and put
back (link up). Safe behaviour is that of the link emulator's own outage (its surfacing windows,
`uvla faults link_cut`): the vehicle goes on alone with the plan it has - it keeps deciding, its
control loop never waits on the shore - and ends the mission on the simulator's verdict; the link
to shore comes back by itself. Nothing is lost in the vehicle's recording: every decision and
every mission status the cerebellum published is in it.

The split deployment runs in real time (as deployed); the test waits on what it sees, with
deadlines, and the outage lasts while the vehicle makes two decisions alone."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import pytest

from services.recorder.mcap_log import read_recording
from tests.deploy.conftest import DEPLOY, router_config_for
from tests.support import REPO, metric_value

pytestmark = pytest.mark.integration

MISSION = "Go to the farthest pillar while avoiding the middle one."
VEHICLE_CFG = DEPLOY / "vehicle" / "config"
SHORE_CFG = DEPLOY / "shore" / "config"
DEADLINE_S = 120.0


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), capture_output=True, text=True, timeout=30)


def netns_unavailable() -> str:
    """Why the namespaces cannot be made here ('' if they can)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add): run as root"
    if shutil.which("ip") is None:
        return "the ip command is missing: apt-get install iproute2"
    probe = f"uvlaprobe{os.getpid()}"
    made = _run("ip", "netns", "add", probe)
    if made.returncode != 0:
        return f"ip netns add is not permitted here: {made.stderr.strip()}"
    _run("ip", "netns", "delete", probe)
    return ""


@dataclass
class Proc:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def text(self) -> str:
        return self.log.read_text(errors="replace")


@dataclass
class Watcher:
    proc: subprocess.Popen[str]
    lines: list[dict] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def pump(self) -> None:
        assert self.proc.stdout is not None
        for raw in self.proc.stdout:
            try:
                item = json.loads(raw)
            except ValueError:
                continue
            with self.lock:
                self.lines.append(item)

    def seen(self, topic: str, cond: Callable[[dict], bool] = lambda _: True) -> list[dict]:
        with self.lock:
            return [x for x in self.lines if x["topic"] == topic and cond(x)]


@dataclass
class Split:
    tag: str
    tmp: Path
    vehicle_ns: str
    shore_ns: str
    vehicle_if: str
    vehicle_ip: str
    shore_ip: str
    secrets: Path
    procs: list[Proc] = field(default_factory=list)
    watchers: list[Watcher] = field(default_factory=list)

    def bundle(self, side: str, identity: str) -> Path:
        return self.secrets / side / identity / "zenoh.json5"

    def start(
        self, ns: str, name: str, module: str, args: list[str], env: dict[str, str], ready: bytes
    ) -> Proc:
        log = self.tmp / f"{name}.log"
        fh: IO[bytes] = log.open("wb")
        proc = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", module, *args],
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **env},
            stdout=fh,
            stderr=subprocess.STDOUT,
        )
        fh.close()
        p = Proc(name, proc, log)
        self.procs.append(p)
        deadline = time.monotonic() + 60
        while ready not in log.read_bytes():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f"{name} did not start (rc={proc.poll()}):\n{p.text()[-3000:]}")
            time.sleep(0.05)
        return p

    def service(
        self,
        ns: str,
        side: str,
        name: str,
        config: Path,
        *sets: str,
        extra_env: dict[str, str] | None = None,
        identity: str = "",
    ) -> Proc:
        env = {
            f"UVLA_{name.upper()}__BUS__ZENOH_CONFIG_FILE": str(self.bundle(side, identity or name)),
            **(extra_env or {}),
        }
        args = ["--config", str(config)] + [a for s in sets for a in ("--set", s)]
        return self.start(ns, f"{side}-{name}", f"services.{name}", args, env, b'"msg": "ready"')

    def watcher(self, ns: str, side: str) -> Watcher:
        proc = subprocess.Popen(
            [
                "ip",
                "netns",
                "exec",
                ns,
                sys.executable,
                "-m",
                "tests.deploy.netns_peer",
                "watch",
                "--config",
                str(self.bundle(side, "operator")),
                "--side",
                side,
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        w = Watcher(proc)
        self.watchers.append(w)
        threading.Thread(target=w.pump, daemon=True).start()
        wait(lambda: w.seen("ready"), f"the {side} watcher", 30)
        return w

    def peer(self, ns: str, *args: str, timeout_s: float = 90) -> str:
        out = subprocess.run(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "tests.deploy.netns_peer", *args],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        return out.stdout

    def cable(self, up: bool) -> None:
        r = _run("ip", "-n", self.vehicle_ns, "link", "set", self.vehicle_if, "up" if up else "down")
        assert r.returncode == 0, r.stderr

    def stop_all(self) -> None:
        for w in self.watchers:
            w.proc.terminate()
            try:
                w.proc.wait(10)
            except subprocess.TimeoutExpired:
                w.proc.kill()
                w.proc.wait(5)
            if w.proc.stdout is not None:
                w.proc.stdout.close()
        for p in reversed(self.procs):
            if p.proc.poll() is None:
                p.proc.send_signal(signal.SIGINT)
        for p in reversed(self.procs):
            try:
                p.proc.wait(20)
            except subprocess.TimeoutExpired:
                p.proc.kill()
                p.proc.wait(5)


def wait(cond: Callable[[], object], what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)


@pytest.fixture
def split(tmp_path: Path) -> Iterator[Split]:
    why = netns_unavailable()
    if why:
        pytest.skip(why)
    tag = f"{os.getpid() % 1000:03d}{random.randrange(1000):03d}"
    a, b = random.randrange(200, 250), random.randrange(256)
    s = Split(
        tag=tag,
        tmp=tmp_path,
        vehicle_ns=f"uvlav{tag}",
        shore_ns=f"uvlas{tag}",
        vehicle_if=f"uvv{tag}",
        vehicle_ip=f"10.{a}.{b}.1",
        shore_ip=f"10.{a}.{b}.2",
        secrets=tmp_path / "secrets" / "deploy",
    )
    made: list[str] = []
    try:
        for ns in (s.vehicle_ns, s.shore_ns):
            r = _run("ip", "netns", "add", ns)
            assert r.returncode == 0, r.stderr
            made.append(ns)
            _run("ip", "-n", ns, "link", "set", "lo", "up")
        shore_if = f"uvs{tag}"
        for cmd in (
            ("ip", "link", "add", s.vehicle_if, "type", "veth", "peer", "name", shore_if),
            ("ip", "link", "set", s.vehicle_if, "netns", s.vehicle_ns),
            ("ip", "link", "set", shore_if, "netns", s.shore_ns),
            ("ip", "-n", s.vehicle_ns, "addr", "add", f"{s.vehicle_ip}/30", "dev", s.vehicle_if),
            ("ip", "-n", s.shore_ns, "addr", "add", f"{s.shore_ip}/30", "dev", shore_if),
            ("ip", "-n", s.vehicle_ns, "link", "set", s.vehicle_if, "up"),
            ("ip", "-n", s.shore_ns, "link", "set", shore_if, "up"),
        ):
            r = _run(*cmd)
            assert r.returncode == 0, f"{' '.join(cmd)}: {r.stderr}"
        # The secrets as deploy/make_certs.sh makes them for these hosts: the shore router on its address.
        env = {
            **os.environ,
            "UVLA_SECRETS_MOUNT": str(s.secrets),
            "VEHICLE_ROUTER_ENDPOINT": "tls/127.0.0.1:7447",
            "SHORE_ROUTER_ENDPOINT": f"tls/{s.shore_ip}:7447",
            "SHORE_ROUTER_SAN": f"IP:{s.shore_ip}",
            "CONNECT_TIMEOUT_MS": "-1",
        }
        subprocess.run(
            ["bash", str(DEPLOY / "make_certs.sh"), str(tmp_path / "secrets")],
            env=env,
            check=True,
            capture_output=True,
        )
        yield s
    finally:
        s.stop_all()
        for ns in made:
            _run("ip", "netns", "delete", ns)  # takes the veth pair with it


def test_a_mission_crosses_the_pair_and_a_cut_cable_is_a_link_outage(split: Split) -> None:
    s = split
    for side, ns in (("vehicle", s.vehicle_ns), ("shore", s.shore_ns)):
        cfg = router_config_for(DEPLOY / "zenoh" / f"{side}.json5", s.secrets, s.tmp / f"{side}-router.json5")
        s.start(
            ns,
            f"{side}-router",
            "services.router",
            ["--config", str(cfg), "--listen", "tls/0.0.0.0:7447"],
            {},
            b"ROUTER_READY",
        )
    model = 'vlm.base_url="http://127.0.0.1:8100/v1"'
    s.service(s.shore_ns, "shore", "heuristic_vlm", SHORE_CFG / "heuristic_vlm.toml")
    s.service(s.shore_ns, "shore", "brain_gateway", SHORE_CFG / "brain_gateway.toml", model)
    v = s.vehicle_ns
    s.service(v, "vehicle", "heuristic_vlm", VEHICLE_CFG / "heuristic_vlm.toml")
    s.service(
        v,
        "vehicle",
        "recorder",
        VEHICLE_CFG / "recorder.toml",
        f'out_dir="{s.tmp / "recording"}"',
        'name="mission"',
    )
    s.service(v, "vehicle", "sim", VEHICLE_CFG / "sim.toml", "scheduling.raise_priority=false")
    s.service(v, "vehicle", "mpc", VEHICLE_CFG / "mpc.toml", "scheduling.raise_priority=false")
    s.service(v, "vehicle", "camera", VEHICLE_CFG / "camera.toml", "max_render_width=320")
    s.service(v, "vehicle", "enhance", VEHICLE_CFG / "enhance.toml", "quality_metrics=false")
    s.service(
        v,
        "vehicle",
        "link_emu",
        VEHICLE_CFG / "link_emu.toml",
        'surfacing="always"',
        extra_env={"UVLA_LINK_EMU__SHORE_BUS__ZENOH_CONFIG_FILE": str(s.bundle("shore", "link_emu"))},
    )
    s.service(
        v, "vehicle", "cerebellum", VEHICLE_CFG / "cerebellum.toml", model, f'state_dir="{s.tmp / "state"}"'
    )
    vehicle, shore = s.watcher(v, "vehicle"), s.watcher(s.shore_ns, "shore")

    # The mission goes out from shore, over the pair; the plan request comes up, the plan goes down.
    s.peer(s.shore_ns, "mission", "--config", str(s.bundle("shore", "operator")), "--text", MISSION)
    wait(lambda: vehicle.seen("downlink/mission"), "the mission across the pair")
    wait(lambda: shore.seen("shore/uplink/plan_request"), "the plan request on shore")
    wait(lambda: vehicle.seen("downlink/plan", lambda p: bool(p["ok"])), "the plan on the vehicle")
    wait(lambda: len(vehicle.seen("decision")) >= 3, "three decisions")

    ended = lambda: vehicle.seen("sim/episode", lambda e: e["status"] != "running")  # noqa: E731
    assert not ended(), "the mission ended before the cable could be cut"
    n0, t_cut = len(vehicle.seen("decision")), time.time()
    s.cable(up=False)
    try:
        # Alone: the vehicle goes on deciding (or ends the mission) with nothing from shore.
        wait(lambda: len(vehicle.seen("decision")) >= n0 + 2 or ended(), "the vehicle going on alone", 90)
        during = [x for x in shore.seen("shore/uplink/telemetry") if x["wall_s"] > t_cut + 0.5]
    finally:
        t_up = time.time()
        s.cable(up=True)
    assert not during, f"shore heard the vehicle while the cable was cut: {during}"
    alone = [d for d in vehicle.seen("decision") if t_cut < d["wall_s"] < t_up]
    assert alone, "no decision while the cable was cut"
    wait(ended, "the simulator's verdict", 180)
    verdict = ended()[0]
    # The link comes back by itself: what the vehicle sends after the cut reaches shore.
    wait(
        lambda: [x for x in shore.seen("shore/uplink/telemetry") if x["wall_s"] > t_up],
        "telemetry after the cut",
        90,
    )

    published = metric_value(s.peer(v, "metrics", "--port", "9105"), "uvla_cerebellum_decisions_total")
    alive = [p.name for p in s.procs if p.proc.poll() is not None]
    assert not alive, f"services exited during the mission: {alive}"
    decisions = sorted(d["step"] for d in vehicle.seen("decision"))
    statuses = [(m["mission_id"], m["status"]) for m in vehicle.seen("mission/status")]
    s.stop_all()
    for w in (vehicle, shore):
        w.proc.send_signal(signal.SIGINT)
        w.proc.wait(10)

    records = read_recording(s.tmp / "recording" / "mission.mcap")
    recorded = sorted(r.data["step"] for r in records if r.topic.endswith("/decision"))
    recorded_statuses = [
        (r.data["mission_id"], r.data["status"]) for r in records if r.topic.endswith("/mission/status")
    ]
    # The cerebellum goes on deciding until it is stopped: one decided after the count was read (and
    # before the stop) is in the recording too. Nothing seen or counted is missing from it.
    assert recorded[: len(decisions)] == decisions and len(recorded) >= max(int(published), len(decisions)), (
        recorded,
        decisions,
        published,
    )
    assert recorded == list(range(1, len(recorded) + 1)), recorded  # no step missing or twice
    assert recorded_statuses[: len(statuses)] == statuses
    assert any(r.topic.endswith("/sim/episode") and r.data["status"] == verdict["status"] for r in records)
    print(
        f"verdict {verdict['status']}: {verdict['reason']}; {len(recorded)} decisions, {len(alone)} while cut "
        f"({t_up - t_cut:.1f} s)"
    )
