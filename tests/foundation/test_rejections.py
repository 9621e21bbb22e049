"""Random bytes on every key leave a running service alive, counting each rejection in /metrics."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from shared import keys
from shared.bus import ZenohBus
from shared.clock import wall_ns
from shared.messages import Ping
from tests.support import Router, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration


def test_garbage_on_every_key_is_counted_and_survived(router: Router, prefix: str, tmp_path: Path) -> None:
    diag = start_service("services.diag", router, prefix, tmp_path)
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            pongs = bus.subscribe(keys.DIAG_PONG)
            time.sleep(0.3)
            for topic in keys.ALL_TOPICS:
                for _ in range(3):
                    bus.publish_raw(bus.key(topic), os.urandom(48))
                bus.publish_raw(bus.key(topic), b"")
            ping_key = bus.key(keys.DIAG_PING)
            deadline = time.monotonic() + 10
            rejected = 0.0
            while time.monotonic() < deadline:
                rejected = metric_value(diag.metrics(), "uvla_messages_rejected_total", key=ping_key)
                if rejected >= 4:
                    break
                time.sleep(0.1)
            assert rejected >= 4
            assert diag.proc.poll() is None
            t = wall_ns()
            bus.publish(keys.DIAG_PING, Ping(stamp_ns=t, seq=7, sent_ns=t))
            pong = pongs.wait(5.0)
            assert pong is not None and pong.seq == 7
    finally:
        assert diag.stop() == 0
