"""Bus hop: round trip through `shared.bus` (typed, validated) vs raw zenoh, same router, same run.

Both echo servers are separate processes on loopback. `shared.bus` side: the diag service echoes
a Ping as a Pong (decode + validate + encode on each end). Raw side: a zenoh subscriber that puts
the payload back unchanged. Round trips are back to back, the two paths alternating in blocks of
BLOCK (a machine whose load drifts would otherwise favour whichever ran in the quieter minute);
figures are medians and p99 in us.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from bench.common import median, percentile, record
from shared import keys
from shared.bus import ZenohBus
from shared.clock import perf_ns
from shared.messages import Ping
from tests.support import bus_config, start_router, start_service, unique_prefix

SIZES = {"64B": (64, 2000), "64KiB": (64 * 1024, 500)}
BLOCK = 100  # round trips per block; the two paths alternate block by block
WARMUP = 50


def raw_echo(endpoint: str, prefix: str) -> None:
    """Child process: echo `<prefix>/raw/ping` to `<prefix>/raw/pong`, byte for byte."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"client"')
    cfg.insert_json5("connect/endpoints", f'["{endpoint}"]')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(cfg) as s:
        pub = s.declare_publisher(f"{prefix}/raw/pong")
        s.declare_subscriber(f"{prefix}/raw/ping", lambda sample: pub.put(sample.payload))
        s.liveliness().declare_token(f"{prefix}/@uvla/health/auv0/raw_echo")
        print("RAW_ECHO_READY", flush=True)
        sys.stdin.read()  # until the parent closes our stdin


class BusPinger:
    """Round trips through `shared.bus`: a Ping out, the diag service's Pong back."""

    def __init__(self, bus: ZenohBus) -> None:
        self.pongs = bus.subscribe(keys.DIAG_PONG)
        self.pub = bus.publisher(keys.DIAG_PING)
        self.seq = 0

    def rtts(self, size: int, n: int) -> list[float]:
        payload = b"\x55" * size
        out = []
        for _ in range(n):
            self.seq += 1
            t0 = perf_ns()
            self.pub.put(Ping(seq=self.seq, sent_ns=t0, payload=payload))
            while (pong := self.pongs.wait(2.0)) is not None and pong.seq != self.seq:
                pass  # a late answer to an earlier ping
            if pong is None:
                raise RuntimeError("diag did not answer")
            out.append((perf_ns() - t0) / 1e3)
        return out


class RawPinger:
    """Round trips through raw zenoh: the payload out, the echo process puts it back unchanged."""

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self.got = threading.Event()
        self.sub = session.declare_subscriber(f"{prefix}/raw/pong", lambda s: self.got.set())
        self.pub = session.declare_publisher(f"{prefix}/raw/ping")

    def rtts(self, size: int, n: int) -> list[float]:
        payload = b"\x55" * size
        out = []
        for _ in range(n):
            self.got.clear()
            t0 = perf_ns()
            self.pub.put(payload)
            if not self.got.wait(2.0):
                raise RuntimeError("raw echo did not answer")
            out.append((perf_ns() - t0) / 1e3)
        return out

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()


def interleaved(bus: BusPinger, raw: RawPinger, size: int, n: int) -> tuple[list[float], list[float]]:
    """n round trips each, in alternating blocks, so both paths see the same machine (load drifts)."""
    bus.rtts(size, WARMUP)
    raw.rtts(size, WARMUP)
    b: list[float] = []
    r: list[float] = []
    while len(b) < n:
        k = min(BLOCK, n - len(b))
        b += bus.rtts(size, k)
        r += raw.rtts(size, k)
    return b, r


def main() -> None:
    import subprocess

    router = start_router()
    prefix = unique_prefix()
    tmp = Path(tempfile.mkdtemp(prefix="uvla-bench-bus-"))
    diag = start_service("services.diag", router, prefix, tmp)
    echo = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"from bench.bench_bus import raw_echo; raw_echo({router.endpoint!r}, {prefix!r})",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        cwd=Path(__file__).resolve().parents[1],
    )
    try:
        assert echo.stdout is not None and b"RAW_ECHO_READY" in echo.stdout.readline()
        figures: dict[str, tuple[float, str]] = {}
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            pinger, raw = BusPinger(bus), RawPinger(bus.session, prefix)
            time.sleep(0.3)  # both subscriptions reach the router
            for label, (size, n) in SIZES.items():
                b, r = interleaved(pinger, raw, size, n)
                figures[f"bus_hop_us_p50_{label}"] = (median(b), "us")
                figures[f"bus_hop_us_p99_{label}"] = (percentile(b, 99), "us")
                figures[f"raw_zenoh_hop_us_p50_{label}"] = (median(r), "us")
                figures[f"raw_zenoh_hop_us_p99_{label}"] = (percentile(r, 99), "us")
                figures[f"bus_vs_raw_p50_ratio_{label}"] = (median(b) / median(r), "x")
            raw.close()
        record(figures)
    finally:
        assert echo.stdin is not None
        echo.stdin.close()
        echo.wait(10)
        if echo.stdout:
            echo.stdout.close()
        diag.stop()
        router.stop()


if __name__ == "__main__":
    main()
