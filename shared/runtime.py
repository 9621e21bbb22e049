"""Process lifecycle for every service: config, logging, metrics, bus, liveliness, signals, loop.

`run_service()` is what a service's `main()` calls. It guarantees the Zenoh session is closed on
every exit path (a callback subscriber would otherwise hang the interpreter at exit), turns
SIGINT/SIGTERM into a clean stop with exit code 0, and exits 2 on a configuration error. The
metrics endpoint and a service's own HTTP side (`serve`) start before the bus: while the router is
unreachable the service says it is waiting for it, serves, and still stops at once on a signal.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol, TypeVar

from shared import metrics
from shared.bus import Bus, ZenohBus
from shared.clock import Clock, SimClock, WallClock
from shared.config import BusConfig, ConfigError, ServiceConfig, load, redacted
from shared.keys import SIM_CLOCK

C = TypeVar("C", bound=ServiceConfig)
log = logging.getLogger("uvla.runtime")

EXIT_OK, EXIT_FAILURE, EXIT_CONFIG = 0, 1, 2
VERSION = "0.1.0"

_STD_ATTRS = set(logging.LogRecord("", 0, "", 0, "", (), None).__dict__) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """One JSON object a line: time, level, service, logger, message and any `extra` fields."""

    def __init__(self, service: str) -> None:
        super().__init__()
        self.service = service

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": round(record.created, 3),
            "level": record.levelname,
            "service": self.service,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for k, v in record.__dict__.items():
            if k not in _STD_ATTRS and not k.startswith("_"):
                out[k] = v
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def setup_logging(service: str, level: str = "INFO") -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter(service))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


class Service(Protocol):
    """A service object: `run(stop)` until `stop` is set. Built from (config, bus, clock)."""

    def run(self, stop: threading.Event) -> None: ...


class RateLoop:
    """Calls a function at a fixed rate on the given clock; counts overruns and work time.

    On a sim clock the period is sim time, so a lockstep simulator paces the loop.
    """

    def __init__(self, name: str, rate_hz: float, clock: Clock) -> None:
        if not rate_hz > 0:
            raise ValueError(f"{name}: rate must be > 0 Hz, got {rate_hz}")
        self.name = name
        self.period_ns = int(1e9 / rate_hz)
        self.clock = clock
        self.overruns = 0
        self.iterations = 0
        self._overrun = metrics.LOOP_OVERRUNS.labels(name)
        self._duration = metrics.LOOP_DURATION.labels(name)

    def run(self, fn: Callable[[], None], stop: threading.Event) -> None:
        next_ns = self.clock.now_ns()
        while not stop.is_set():
            t0 = time.perf_counter()
            fn()
            self._duration.observe(time.perf_counter() - t0)
            self.iterations += 1
            next_ns += self.period_ns
            now = self.clock.now_ns()
            if now > next_ns:
                self.overruns += 1
                self._overrun.inc()
                # Skip missed ticks rather than bursting to catch up.
                next_ns = now
                continue
            if not self.clock.sleep_until_ns(next_ns, stop):
                return


class _Stopper:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.signals = 0

    def __call__(self, signum: int, frame: Any) -> None:
        self.signals += 1
        if self.signals > 2:
            os._exit(EXIT_FAILURE)  # third signal: the service is stuck; give up at once
        log.info("stop requested", extra={"signal": signal.Signals(signum).name})
        self.event.set()


def _watch_parent(stop: threading.Event) -> None:
    parent = os.getppid()
    while not stop.wait(0.5):
        if os.getppid() != parent:
            log.warning("launcher is gone; stopping")
            stop.set()


def parse_args(service: str, argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=service, description=f"UnderwaterVLA {service} service")
    p.add_argument("--config", "-c", help="TOML file ([<service>] table or the whole file)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key (dotted)"
    )
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    return p.parse_args(argv)


class Closeable(Protocol):
    def close(self) -> None: ...


WAITING_LOG_EVERY_S = 30.0  # while the router stays unreachable, say so again this often


def connect_bus(cfg: BusConfig, stop: threading.Event, service: str) -> ZenohBus | None:
    """The bus session, opened on a helper thread so that a stop request is seen while Zenoh waits
    for the router (the open call blocks in native code for as long as `connect_timeout_ms` allows).
    None if `stop` was set first; a session that opens after that is closed at once."""
    lock = threading.Lock()
    done = threading.Event()
    result: dict[str, Any] = {}

    def opener() -> None:
        try:
            bus = ZenohBus.open(cfg)
        except ConnectionError as e:
            result["error"] = e
        else:
            with lock:
                abandoned = stop.is_set()
                if not abandoned:
                    result["bus"] = bus
            if abandoned:
                bus.close()
        done.set()

    threading.Thread(target=opener, daemon=True, name="bus-connect").start()
    next_log = time.monotonic() + 1.0
    while not done.wait(0.05):
        if stop.is_set():
            with lock:
                if "bus" not in result:
                    log.info("stopped while waiting for the router", extra={"service": service})
                    return None
            break
        if time.monotonic() >= next_log:
            log.warning(
                "waiting for the router",
                extra={
                    "connect": list(cfg.connect),
                    "mode": cfg.mode,
                    "zenoh_config_file": cfg.zenoh_config_file or None,
                },
            )
            next_log = time.monotonic() + WAITING_LOG_EVERY_S
    if "error" in result:
        raise result["error"]
    bus: ZenohBus = result["bus"]
    return bus


def run_service(
    service: str,
    config_cls: type[C],
    factory: Callable[[C, Bus, Clock], Service],
    argv: Sequence[str] | None = None,
    *,
    serve: Callable[[C], Closeable] | None = None,
) -> int:
    """Run one service process to completion; returns its exit code.

    `serve(config)` starts what the service offers apart from the bus (an HTTP server) before the
    bus is opened; it is closed on the way out. A ConfigError from it exits 2."""
    args = parse_args(service, argv)
    try:
        cfg = load(config_cls, service, file=args.config, env=os.environ, overrides=args.set)
    except ConfigError as e:
        print(f"{service}: configuration error: {e}", file=sys.stderr)
        return EXIT_CONFIG
    if args.print_config:
        print(json.dumps(redacted(cfg), indent=2))
        return EXIT_OK
    setup_logging(service, cfg.log_level)
    stopper = _Stopper()
    signal.signal(signal.SIGINT, stopper)
    signal.signal(signal.SIGTERM, stopper)
    if cfg.watch_parent:
        threading.Thread(
            target=_watch_parent, args=(stopper.event,), daemon=True, name="watch-parent"
        ).start()

    server = None
    if cfg.metrics_port >= 0:
        try:
            server = metrics.MetricsServer(cfg.metrics_host, cfg.metrics_port)
        except OSError as e:
            log.error("cannot serve metrics", extra={"port": cfg.metrics_port, "error": str(e)})
            return EXIT_CONFIG
    log.info(
        "starting",
        extra={"config": redacted(cfg), "metrics_port": server.port if server else None, "pid": os.getpid()},
    )
    metrics.SERVICE_UP.labels(service).set(1)
    metrics.SERVICE_INFO.labels(service, cfg.bus.vehicle_id, VERSION).set(1)
    code = EXIT_OK
    side: Closeable | None = None
    try:
        if serve is not None:
            side = serve(cfg)
        bus = connect_bus(cfg.bus, stopper.event, service)
        if bus is None:  # stopped before the router was reachable: a clean stop
            return EXIT_OK
        with bus:
            clock: Clock
            if cfg.clock == "sim":
                sim_clock = SimClock()
                bus.on_message(SIM_CLOCK, lambda m: sim_clock.update(m.stamp_ns))
                clock = sim_clock
            else:
                clock = WallClock()
            svc = factory(cfg, bus, clock)
            bus.declare_token(service)
            log.info("ready", extra={"health_key": bus.health_key(service)})
            try:
                svc.run(stopper.event)
            finally:
                close = getattr(svc, "close", None)
                if callable(close):
                    close()
    except ConfigError as e:
        log.error("configuration error", extra={"error": str(e)})
        code = EXIT_CONFIG
    except ConnectionError as e:
        log.error("bus unavailable", extra={"error": str(e)})
        code = EXIT_FAILURE
    except Exception:
        log.exception("service failed")
        code = EXIT_FAILURE
    finally:
        metrics.SERVICE_UP.labels(service).set(0)
        for part in (side, server):
            if part is not None:
                try:
                    part.close()
                except Exception:  # closing what is left must not change the exit code
                    log.exception("error while closing", extra={"part": type(part).__name__})
        log.info("stopped", extra={"exit_code": code})
    return code
