"""A bus peer that runs inside a network namespace for tests/deploy/test_netns_split.py
(`ip netns exec NS python -m tests.deploy.netns_peer ...`): the test process itself stays in the
root namespace, which reaches neither router.

    watch   --config BUNDLE --side vehicle|shore   one JSON line per message of interest, as it arrives
    mission --config BUNDLE --text TEXT             the shore operator's mission, once the link listens
    metrics --port N                                a service's /metrics text (inside the namespace)
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
import urllib.request
from collections.abc import Sequence
from typing import Any

from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import Mission
from shared.wire import encode

WATCHED = {
    "vehicle": (
        keys.DECISION,
        keys.DOWNLINK_PLAN,
        keys.DOWNLINK_MISSION,
        keys.SIM_EPISODE,
        keys.MISSION_STATUS,
        keys.LINK_STATE,
    ),
    "shore": (keys.SHORE_PLAN_REQUEST, keys.SHORE_TELEMETRY, keys.SHORE_PLAN),
}
FIELDS = ("step", "status", "reason", "request_id", "surfaced", "mission_id", "ok")


def _line(topic: str, msg: Any, lock: threading.Lock) -> None:
    out = {"topic": topic, "stamp_s": msg.stamp_ns / 1e9, "wall_s": time.time()}
    out.update({f: getattr(msg, f) for f in FIELDS if hasattr(msg, f)})
    with lock:
        sys.stdout.write(json.dumps(out, default=str) + "\n")
        sys.stdout.flush()


def watch(config: str, side: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    lock = threading.Lock()
    with ZenohBus.open(BusConfig(zenoh_config_file=config)) as bus:
        for topic in WATCHED[side]:
            name = topic.template.replace("uvla/{v}/", "").replace("uvla/shore/{v}/", "shore/")
            bus.on_message(topic, lambda m, name=name: _line(name, m, lock))
        _line("ready", Mission(mission_id=0, text="-"), lock)
        stop.wait()
    return 0


def mission(config: str, text: str, timeout_s: float = 60.0) -> int:
    with ZenohBus.open(BusConfig(zenoh_config_file=config)) as bus:
        pub = bus.session.declare_publisher(bus.key(keys.SHORE_MISSION))
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching:  # the link emulator's subscription, across the veth
            if time.monotonic() > deadline:
                print("no subscriber for the mission", file=sys.stderr)
                return 1
            time.sleep(0.05)
        pub.put(encode(Mission(mission_id=1, text=text)))
        time.sleep(0.5)  # let the sample leave before the session closes
    print("sent", flush=True)
    return 0


def metrics(port: int) -> int:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as r:
        sys.stdout.write(r.read().decode())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="netns_peer")
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("watch")
    w.add_argument("--config", required=True)
    w.add_argument("--side", choices=sorted(WATCHED), required=True)
    m = sub.add_parser("mission")
    m.add_argument("--config", required=True)
    m.add_argument("--text", required=True)
    r = sub.add_parser("metrics")
    r.add_argument("--port", type=int, required=True)
    a = p.parse_args(argv)
    if a.cmd == "watch":
        return watch(a.config, a.side)
    if a.cmd == "mission":
        return mission(a.config, a.text)
    return metrics(a.port)


if __name__ == "__main__":
    raise SystemExit(main())
