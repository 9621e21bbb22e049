"""Foxglove live view: the channels of a recording, served live with Foxglove's own SDK.

Consumes every topic of `shared.keys` on the vehicle's and the shore's key spaces (raw, like the
recorder); produces, on a Foxglove WebSocket server (`ws://host:port`, protocol
`foxglove.sdk.v1` / `foxglove.websocket.v1`), the project's own JSON channels and the Foxglove
channels of `shared.foxglove_view`, with the same bytes the recorder writes. Log time is sim
time in a simulation (the server also advertises it as its time, so Foxglove's clock runs in sim
time). It only reads the bus; it never sits in the control loop.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Sequence

import foxglove
from foxglove.websocket import Capability
from prometheus_client import Counter, Gauge

from services.foxglove_live.config import FoxgloveLiveConfig
from shared import keys
from shared.bus import Bus
from shared.clock import Clock, wall_ns
from shared.foxglove_view import LogClock, Sample, build_view, own_sample, own_topic
from shared.messages import SimClock
from shared.runtime import run_service
from shared.wire import DecodeError, Message, decode

log = logging.getLogger("uvla.foxglove_live")

SERVED = Counter("uvla_foxglove_live_messages_total", "Messages handed to the Foxglove server", ["topic"])
QUEUE = Gauge("uvla_foxglove_live_queue_depth", "Messages received but not yet served")
VIEW_ERRORS = Counter("uvla_foxglove_live_errors_total", "Messages whose Foxglove conversion failed")


class FoxgloveLive:
    def __init__(self, config: FoxgloveLiveConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.bus = bus
        self.table = {bus.key(t): t for t in keys.ALL_TOPICS}
        self.log_clock = LogClock(config.foxglove.log_time)
        self.view = build_view(config.foxglove, bus.vehicle_id)
        self.view_errors = 0
        # A context of our own: the SDK's global one would also feed any other sink in this process.
        self.context = foxglove.Context()
        self.channels: dict[str, foxglove.Channel] = {}
        self.server = foxglove.start_server(
            name=config.server_name,
            host=config.host,
            port=config.port,
            context=self.context,
            capabilities=[Capability.Time],
            message_backlog_size=config.message_backlog,
        )
        self.port = self.server.port
        self.inboxes = [
            bus.subscribe_raw(bus.key_of("uvla/{v}/**"), depth=config.queue_depth),
            bus.subscribe_raw(bus.key_of("uvla/shore/{v}/**"), depth=config.queue_depth),
        ]
        log.info("serving", extra={"url": f"ws://{config.host}:{self.port}", "vehicle": bus.vehicle_id})

    def _channel(self, s: Sample) -> foxglove.Channel:
        ch = self.channels.get(s.topic)
        if ch is None:
            schema = foxglove.Schema(name=s.schema_name, encoding=s.schema_encoding, data=s.schema_data)
            ch = foxglove.Channel(
                s.topic, schema=schema, message_encoding=s.message_encoding, context=self.context
            )
            self.channels[s.topic] = ch
        return ch

    def handle(self, key: str, data: bytes, receipt_ns: int) -> None:
        topic = self.table.get(key)
        if topic is None:
            self.bus.reject(key, "unknown_key")
            return
        try:
            msg: Message = decode(topic.msg, data)
        except DecodeError as e:
            self.bus.reject(key, e.reason, e.detail)
            return
        log_ns = self.log_clock.log_ns(msg, receipt_ns)
        samples = [own_sample(own_topic(topic, self.bus.vehicle_id), msg, log_ns)]
        try:
            samples += self.view.feed(topic, msg, log_ns)
        except Exception:  # a conversion bug costs the Foxglove channels of this message, never the view
            VIEW_ERRORS.inc()
            self.view_errors += 1
            if self.view_errors == 1:
                log.exception("foxglove conversion failed", extra={"schema": msg.SCHEMA})
        for s in samples:
            self._channel(s).log(s.data, log_time=s.log_ns)
            SERVED.labels(s.topic).inc()
        if isinstance(msg, SimClock):
            self.server.broadcast_time(log_ns)

    def step(self) -> int:
        """Serve what has arrived. Returns the number of bus messages handled."""
        n = 0
        for inbox in self.inboxes:
            while (item := inbox.take()) is not None:
                self.handle(item[0], item[1], wall_ns())
                n += 1
        QUEUE.set(sum(len(i) for i in self.inboxes))
        return n

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if self.step() == 0:
                self.bus.wait_activity(0.05)

    def close(self) -> None:
        self.server.stop()
        log.info("stopped serving", extra={"channels": len(self.channels)})


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("foxglove_live", FoxgloveLiveConfig, FoxgloveLive, argv)
