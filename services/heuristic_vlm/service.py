"""heuristic_vlm: serves the rule-based model over HTTP (OpenAI-compatible) for both brains.

Consumes and produces nothing on the bus (it declares its liveliness token like every service);
its interface is `http://<host>:<port>/v1/chat/completions`. It never reads the scenario or the
simulator: what it knows comes from each request's text and image.
"""

from __future__ import annotations

import dataclasses
import logging
import socketserver
import threading
from collections.abc import Sequence
from wsgiref.simple_server import WSGIRequestHandler, WSGIServer, make_server

from services.heuristic_vlm.app import App, Faults
from services.heuristic_vlm.policy import PolicyParams
from services.heuristic_vlm.vision import CameraModel
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority

log = logging.getLogger("uvla.heuristic_vlm")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HeuristicVlmConfig(ServiceConfig):
    host: str = "127.0.0.1"
    port: int = 8100  # 0: pick a free port (logged as "listening")
    model_id: str = "uvla-heuristic"
    # What the policy knows about its camera and the mission's objects (not the scenario).
    hfov_deg: float = 80.0
    pillar_radius_m: float = 0.25
    camera_ahead_m: float = 0.2
    stop_surface_m: float = 0.5
    pass_margin_m: float = 0.3
    # Fault injection, for tests of the clients' fallbacks against a real server ([heuristic_vlm.faults]).
    faults: Faults = dataclasses.field(default_factory=Faults)
    # The executor's model answers on the decision path: ahead of background work, behind the control
    # loop (shared/sched.py). Raised once the HTTP side runs, so its request threads inherit it.
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError("port: must be in 0..65535")
        if not 10.0 <= self.hfov_deg <= 170.0:
            raise ConfigError("hfov_deg: must be in [10, 170]")
        if self.pillar_radius_m <= 0:
            raise ConfigError("pillar_radius_m: must be > 0")

    def policy_params(self) -> PolicyParams:
        cam = CameraModel(
            hfov_deg=self.hfov_deg, pillar_radius_m=self.pillar_radius_m, camera_ahead_m=self.camera_ahead_m
        )
        return PolicyParams(camera=cam, stop_surface_m=self.stop_surface_m, pass_margin_m=self.pass_margin_m)


class _ThreadingWSGIServer(socketserver.ThreadingMixIn, WSGIServer):
    daemon_threads = True  # a request stuck in an injected delay must not block shutdown
    allow_reuse_address = True


class _QuietHandler(WSGIRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - stdlib signature
        log.debug("http " + format % args)


class HttpServer:
    """A WSGI app on a threading HTTP server; `port` is the bound port (0 in config = free)."""

    def __init__(self, app: App, host: str, port: int) -> None:
        self._server = make_server(
            host, port, app, server_class=_ThreadingWSGIServer, handler_class=_QuietHandler
        )
        self.host = host
        self.port: int = self._server.server_port
        self._thread = threading.Thread(
            target=self._server.serve_forever,
            kwargs={"poll_interval": 0.2},
            daemon=True,
            name="heuristic-vlm-http",
        )
        self._thread.start()

    @property
    def base_url(self) -> str:
        return f"http://{self.host}:{self.port}/v1"

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)


def serve_http(config: HeuristicVlmConfig) -> HttpServer:
    """The model's HTTP side. It starts before the bus (shared.runtime), so the brains can reach the
    model while the router is still down."""
    app = App(config.model_id, config.faults, config.policy_params())
    try:
        http = HttpServer(app, config.host, config.port)
    except OSError as e:
        raise ConfigError(f"port: cannot listen on {config.host}:{config.port}: {e.strerror}") from None
    log.info("listening", extra={"url": http.base_url, "http_port": http.port, "model": config.model_id})
    return http


class HeuristicVlm:
    """The bus side: nothing but the liveliness token (the HTTP side is `serve_http`)."""

    def __init__(self, config: HeuristicVlmConfig, bus: Bus, clock: Clock) -> None:
        self.config = config

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "heuristic_vlm")
        stop.wait()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("heuristic_vlm", HeuristicVlmConfig, HeuristicVlm, argv, serve=serve_http)
