"""Recorder: subscribes to the vehicle's and the shore's key spaces and writes every valid message.

Consumes every topic of `shared.keys` (raw, so one subscription per side catches them all);
produces `<out_dir>/<name>.mcap` and `<name>.decisions.jsonl`. Messages are queued on the receive
thread and written by `step()`; the MCAP is flushed every `flush_interval_s` and at the end of every
batch that holds a decision or a motion's end (the records a mission is judged by), the JSONL on every
line, so a crash loses at most the last flush interval of telemetry and no decided step.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from prometheus_client import Counter, Gauge

from services.recorder.mcap_log import McapLog
from shared import keys
from shared.bus import Bus
from shared.clock import Clock, wall_ns
from shared.config import ConfigError, ServiceConfig
from shared.foxglove_view import FoxgloveViewConfig, LogClock, build_view
from shared.messages import Decision, Episode, MotionStatus
from shared.runtime import run_service
from shared.wire import DecodeError, Message, decode, to_jsonable

log = logging.getLogger("uvla.recorder")

RECORDED = Counter("uvla_recorder_messages_total", "Messages written to the recording", ["topic"])
QUEUE = Gauge("uvla_recorder_queue_depth", "Messages received but not yet written")
VIEW_ERRORS = Counter("uvla_recorder_foxglove_errors_total", "Messages whose Foxglove conversion failed")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RecorderConfig(ServiceConfig):
    out_dir: str = "out/recordings"
    name: str = ""  # file stem; default: mission-<UTC time>
    flush_interval_s: float = 1.0
    record_nav_every: int = 1  # keep every n-th NavState/SimClock (1 = all)
    queue_depth: int = 200_000
    foxglove: FoxgloveViewConfig = dataclasses.field(
        default_factory=FoxgloveViewConfig
    )  # the Foxglove channels

    def __post_init__(self) -> None:
        if not self.flush_interval_s > 0:
            raise ConfigError("flush_interval_s: must be > 0")
        if self.record_nav_every < 1:
            raise ConfigError("record_nav_every: must be >= 1")


def topic_table(bus: Bus) -> dict[str, keys.Topic[Message]]:
    """Bus key -> topic, for every topic of the registry."""
    return {bus.key(t): t for t in keys.ALL_TOPICS}


class Recorder:
    def __init__(self, config: RecorderConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.bus = bus
        out = Path(config.out_dir)
        stem = config.name or time.strftime("mission-%Y%m%dT%H%M%SZ", time.gmtime())
        # A restarted recorder never overwrites: it starts the next segment (stem.1.mcap, ...);
        # the decision log is appended to.
        self.path = out / f"{stem}.mcap"
        n = 0
        while self.path.exists():
            n += 1
            self.path = out / f"{stem}.{n}.mcap"
        self.jsonl_path = out / f"{stem}.decisions.jsonl"
        self.mcap = McapLog(self.path, {"vehicle": bus.vehicle_id, "prefix": bus.key_prefix})
        out.mkdir(parents=True, exist_ok=True)
        self.jsonl = open(self.jsonl_path, "a", encoding="utf-8")  # noqa: SIM115 - closed in close()
        self.table = topic_table(bus)
        strip = len(bus.key_prefix.strip("/")) + 1 if bus.key_prefix else 0
        self.names = {k: "/" + k[strip:] for k in self.table}
        self.inboxes = [
            bus.subscribe_raw(bus.key_of(keys.VEHICLE_WILDCARD), depth=config.queue_depth),
            bus.subscribe_raw(bus.key_of(keys.SHORE_WILDCARD), depth=config.queue_depth),
        ]
        self._nav_count = 0
        self._last_flush = time.monotonic()
        self._flush_due = False  # a decision or a motion's end is written but not yet flushed
        self.episode: Episode | None = None
        self.log_clock = LogClock(config.foxglove.log_time)
        self.view = build_view(config.foxglove, bus.vehicle_id)
        self.view_errors = 0
        log.info("recording", extra={"path": str(self.path), "decisions": str(self.jsonl_path)})

    def handle(self, key: str, data: bytes, log_ns: int) -> None:
        topic = self.table.get(key)
        if topic is None:
            self.bus.reject(key, "unknown_key")
            return
        try:
            msg = decode(topic.msg, data)
        except DecodeError as e:
            self.bus.reject(key, e.reason, e.detail)
            return
        log_ns = self.log_clock.log_ns(msg, log_ns)
        if topic in (keys.NAV_STATE, keys.SIM_CLOCK):
            self._nav_count += 1
            if self._nav_count % self.config.record_nav_every:
                return
        name = self.names[key]
        self.mcap.write(name, msg, log_ns)
        RECORDED.labels(name).inc()
        self._write_view(topic, msg, log_ns)
        if isinstance(msg, Decision):
            self.jsonl.write(json.dumps(to_jsonable(msg)) + "\n")
            self.jsonl.flush()
            self._flush_due = True
        elif isinstance(msg, MotionStatus) and msg.done:
            self._flush_due = True
        elif isinstance(msg, Episode):
            self.episode = msg

    def _write_view(self, topic: keys.Topic[Message], msg: Message, log_ns: int) -> None:
        try:
            samples = self.view.feed(topic, msg, log_ns)
        except Exception:  # a conversion bug must cost the Foxglove channels, never the recording
            VIEW_ERRORS.inc()
            self.view_errors += 1
            if self.view_errors == 1:
                log.exception("foxglove conversion failed", extra={"schema": msg.SCHEMA})
            return
        for s in samples:
            self.mcap.write_sample(s)
            RECORDED.labels(s.topic).inc()

    def step(self) -> int:
        """Write what has arrived; flush when due. Returns the number of messages handled."""
        n = 0
        for inbox in self.inboxes:
            while (item := inbox.take()) is not None:
                self.handle(item[0], item[1], wall_ns())
                n += 1
        QUEUE.set(sum(len(i) for i in self.inboxes))
        now = time.monotonic()
        if self._flush_due or now - self._last_flush >= self.config.flush_interval_s:
            self.mcap.flush()
            self._last_flush = now
            self._flush_due = False
        return n

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            if self.step() == 0:
                self.bus.wait_activity(0.05)
        self.step()

    def close(self) -> None:
        self.step()
        self.mcap.close()
        self.jsonl.close()
        log.info("recording closed", extra={"path": str(self.path), "messages": self.mcap.messages})


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("recorder", RecorderConfig, Recorder, argv)
