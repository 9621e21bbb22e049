"""Diag: echoes every Ping as a Pong, so `uvla ping` and the bench can time a bus round trip.

The answer is made on the receive path (decode, validate, build, encode, put: microseconds, no
waiting), so a round trip times the typed bus itself, not a hand-over to the service's thread.

Consumes `diag/ping` (queued); produces `diag/pong`. No other state.
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence

from prometheus_client import Counter

from shared import keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ServiceConfig
from shared.messages import Ping, Pong
from shared.runtime import run_service

ECHOED = Counter("uvla_diag_echoed_total", "Pings answered")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DiagConfig(ServiceConfig):
    responder: str = "diag"


def answer(ping: Ping, responder: str) -> Pong:
    return Pong(
        stamp_ns=ping.stamp_ns, seq=ping.seq, sent_ns=ping.sent_ns, payload=ping.payload, responder=responder
    )


class Diag:
    """Pings in, pongs out."""

    def __init__(self, config: DiagConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.pongs = bus.publisher(keys.DIAG_PONG)
        self.answered = threading.Event()  # set after each answer (for a caller that waits on one)
        bus.on_message(keys.DIAG_PING, self._answer)

    def _answer(self, ping: Ping) -> None:
        self.pongs.put(answer(ping, self.config.responder))
        ECHOED.inc()
        self.answered.set()

    def step(self, timeout_s: float, stop: threading.Event) -> bool:
        """Wait up to `timeout_s` for the next answer (they are sent as pings arrive)."""
        got = self.answered.wait(timeout_s)
        self.answered.clear()
        return got

    def run(self, stop: threading.Event) -> None:
        stop.wait()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("diag", DiagConfig, Diag, argv)
