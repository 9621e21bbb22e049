"""MAVLink figures: the bridge's latency and the case study through MAVLink against the native run.

- `mavlink_bridge_latency_ms_p50` / `_p99`: from a ThrusterCmd put on the bus to its
  MANUAL_CONTROL on the wire (a UDP relay between the bridge and the ArduSub emulator reads it),
  both ends timed in this process on one clock. Real router, real bridge and emulator processes.
- `mavlink_vs_native_path_rms_m`: the case study with the same seed, natively (lockstep) and
  through MAVLink (emulator + bridge, real time); RMS over the MAVLink run's nav/state positions of
  their distance to the native path (a polyline), so timing differences do not count, only where
  the vehicle went. Also `mavlink_vs_native_path_max_m` (the largest such distance).

Run: `.venv/bin/python -m bench.run mavlink` (about 2 minutes). Timings are noisy on a shared machine.
"""

from __future__ import annotations

import select
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import median, percentile, record

CASE = "Go to the farthest pillar while avoiding the middle one."


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Sniffer:
    """Relays vehicle <-> bridge datagrams and times each MANUAL_CONTROL the bridge sends."""

    def __init__(self, listen_port: int, dst_port: int) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", listen_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.dst = ("127.0.0.1", dst_port)
        self.vehicle: tuple[str, int] | None = None
        self.seen: list[tuple[int, int]] = []  # (wall ns, x)
        self.stop = threading.Event()
        self.t = threading.Thread(target=self._run, daemon=True)
        self.t.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            ready, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self.a:
                    self.vehicle = addr
                    self.b.sendto(data, self.dst)
                    continue
                t = time.time_ns()
                if self.vehicle is not None:
                    self.a.sendto(data, self.vehicle)
                for m in self.parser.parse_buffer(data) or []:
                    if m.get_type() == "MANUAL_CONTROL":
                        self.seen.append((t, m.x))

    def close(self) -> None:
        self.stop.set()
        self.t.join(1)
        self.a.close()
        self.b.close()


def latency(n: int = 400) -> tuple[float, float]:
    from shared import keys
    from shared.bus import ZenohBus
    from shared.messages import Mission, ThrusterCmd
    from tests.support import bus_config, start_router, start_service, unique_prefix

    router = start_router()
    prefix = unique_prefix()
    tmp = Path(tempfile.mkdtemp(prefix="bench_mavlink_"))
    vport, bport = _free_udp(), _free_udp()
    sniff = Sniffer(vport, bport)
    procs = []
    try:
        procs.append(
            start_service(
                "services.ardusub_emu",
                router,
                prefix,
                tmp,
                [
                    "--config",
                    "deploy/local/ardusub_emu.toml",
                    "--set",
                    f'endpoint="udpout:127.0.0.1:{vport}"',
                ],
            )
        )
        procs.append(
            start_service(
                "services.mavlink_bridge",
                router,
                prefix,
                tmp,
                [
                    "--config",
                    "deploy/local/mavlink_bridge.toml",
                    "--set",
                    f'endpoint="udpin:127.0.0.1:{bport}"',
                ],
            )
        )
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            status, navs = bus.subscribe(keys.VEHICLE_STATUS), bus.subscribe(keys.NAV_STATE)
            thr = bus.publisher(keys.THRUSTERS_CMD)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and not ((s := status.last()) and s.link_ok):
                time.sleep(0.05)
            bus.publisher(keys.MISSION).put(Mission(mission_id=1, text="bench"))
            while time.monotonic() < deadline and not ((s := status.last()) and s.armed):
                time.sleep(0.05)
            put_ns: dict[int, int] = {}
            i = 0
            while i < n and time.monotonic() < deadline + 60:
                nav = navs.wait(0.2)
                if nav is None:
                    continue
                # A distinct surge input per command (its MANUAL_CONTROL is found by x), alternating
                # forward and back so the vehicle stays near its start.
                x = (100 + i // 2) * (1 if i % 2 == 0 else -1)
                f = x / 1000 * 129.683 / 4 / 0.70710678
                t = time.time_ns()
                thr.put(ThrusterCmd(forces_n=(f, f, -f, -f, 0, 0, 0, 0), state_seq=nav.seq, source="bench"))
                put_ns[x] = t
                i += 1
            time.sleep(0.3)
        lat = []
        firsts: dict[int, int] = {}
        for t, x in sniff.seen:
            if x in put_ns and t >= put_ns[x] and x not in firsts:
                firsts[x] = t
        lat = [(firsts[x] - put_ns[x]) / 1e6 for x in firsts]
        print(f"  {len(lat)} of {len(put_ns)} commands matched on the wire")
        return median(lat), percentile(lat, 99)
    finally:
        for p in reversed(procs):
            p.stop()
        sniff.close()
        router.stop()


def _path(recording: Path) -> np.ndarray:
    from services.recorder.mcap_log import read_recording

    pts = [r.data["position_ned_m"] for r in read_recording(recording) if r.topic.endswith("nav/state")]
    return np.array([(p[0], p[1]) for p in pts], dtype=float)


def _dist_to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    proj = a + t[:, None] * ab
    return float(np.min(np.linalg.norm(proj - p, axis=1)))


def path_difference(seed: int = -1) -> tuple[float, float, str, str]:
    from services.mission.cli import mavlink_options
    from services.mission.runner import MissionOptions, run_mission

    out_dir = Path(tempfile.mkdtemp(prefix="bench_mavlink_paths_"))
    native = run_mission(
        MissionOptions(text=CASE, seed=seed, report_dir=str(out_dir / "native")), out=sys.stderr
    )
    mav = run_mission(
        mavlink_options(MissionOptions(text=CASE, seed=seed, report_dir=str(out_dir / "mavlink"))),
        out=sys.stderr,
    )
    a, b = _path(out_dir / "native" / "mission.mcap"), _path(out_dir / "mavlink" / "mission.mcap")
    d = np.array([_dist_to_polyline(p, a) for p in b])
    return float(np.sqrt(np.mean(d**2))), float(np.max(d)), native.status, mav.status


def main() -> None:
    p50, p99 = latency()
    rms, worst, native, mav = path_difference()
    print(f"  native run: {native}; MAVLink run: {mav}")
    record(
        {
            "mavlink_bridge_latency_ms_p50": (p50, "ms"),
            "mavlink_bridge_latency_ms_p99": (p99, "ms"),
            "mavlink_vs_native_path_rms_m": (rms, "m"),
            "mavlink_vs_native_path_max_m": (worst, "m"),
        }
    )


if __name__ == "__main__":
    main()
