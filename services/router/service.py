"""`uvla router`: a Zenoh router on a configurable endpoint (loopback by default).

On hosts with Docker, the official `eclipse/zenoh` image plays this role with the same JSON5
files from `deploy/`; here (and in CI) a Python session in router mode does.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence

import zenoh

from shared.runtime import EXIT_CONFIG, EXIT_OK, setup_logging
from shared.sched import SchedulingConfig, raise_priority

log = logging.getLogger("uvla.router")
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(listen: Sequence[str], config_file: str = "", connect: Sequence[str] = ()) -> zenoh.Config:
    c = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps("router"))
    if not config_file:
        c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return c


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="uvla router", description="Run a Zenoh router for the UnderwaterVLA stack"
    )
    p.add_argument("--listen", "-l", action="append", default=[], help=f"endpoint (default {DEFAULT_LISTEN})")
    p.add_argument("--connect", "-e", action="append", default=[], help="another router to join")
    p.add_argument("--config", "-c", default="", help="Zenoh JSON5 config (auth, ACL, TLS)")
    p.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING or ERROR")
    p.add_argument(
        "--raise-priority",
        action="store_true",
        help="SCHED_FIFO where permitted, else nice -10 (it relays the control loop's states and commands)",
    )
    args = p.parse_args(argv)
    setup_logging("router", args.log_level)
    listen = args.listen or ([] if args.config else [DEFAULT_LISTEN])
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        cfg = router_config(listen, args.config, args.connect)
        session = zenoh.open(cfg)
    except (zenoh.ZError, OSError, ValueError) as e:
        print(f"router: cannot start: {e}", file=sys.stderr)
        return EXIT_CONFIG
    with session:
        if args.raise_priority:  # after open: Zenoh's threads exist now and are raised with the main one
            raise_priority(SchedulingConfig(raise_priority=True), "router")
        log.info("router ready", extra={"zid": str(session.zid()), "listen": listen, "config": args.config})
        print("ROUTER_READY", flush=True)
        stop.wait()
    log.info("router stopped")
    return EXIT_OK
