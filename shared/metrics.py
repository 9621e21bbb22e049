"""Prometheus metrics shared by every service, and the per-service HTTP endpoint.

Names follow Prometheus conventions: `uvla_` prefix, base units, `_total` for counters,
`_seconds` for durations. Services define their own metrics beside their service class.
"""

from __future__ import annotations

import threading
from wsgiref.simple_server import WSGIServer

from prometheus_client import Counter, Gauge, Histogram, start_http_server

MESSAGES_RECEIVED = Counter("uvla_messages_received_total", "Messages decoded from the bus", ["key"])
MESSAGES_PUBLISHED = Counter("uvla_messages_published_total", "Messages published on the bus", ["key"])
MESSAGES_REJECTED = Counter(
    "uvla_messages_rejected_total",
    "Messages dropped because they did not decode or validate",
    ["key", "reason"],
)
MESSAGES_DROPPED = Counter(
    "uvla_messages_dropped_total", "Valid messages dropped because an input queue was full", ["key"]
)
LOOP_OVERRUNS = Counter(
    "uvla_loop_overruns_total", "Rate-loop iterations that missed their deadline", ["loop"]
)
LOOP_DURATION = Histogram(
    "uvla_loop_duration_seconds",
    "Work time of one rate-loop iteration",
    ["loop"],
    buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 1.0),
)
# Not `service`/`vehicle`: those are target labels of the scrape configs (deploy/prometheus), and
# Prometheus would rename ours to `exported_service`.
SERVICE_UP = Gauge("uvla_service_up", "1 while the service runs", ["uvla_service"])
SERVICE_INFO = Gauge(
    "uvla_service_info", "Static information on the service", ["uvla_service", "uvla_vehicle", "version"]
)


class MetricsServer:
    """Serves /metrics for this process. Port 0 picks a free one (see `.port`)."""

    def __init__(self, host: str, port: int) -> None:
        server, thread = start_http_server(port, addr=host)
        self._server: WSGIServer = server
        self._thread: threading.Thread = thread
        self.port: int = server.server_port
        self.host = host

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
