"""Stack start-up: the whole local stack (`uvla up`'s default stack file) from nothing to every
service's health token visible, and its orderly stop.

stack_start_s: the launcher's `start()` (router, then each layer of services, each ready when its
liveliness token appears), median of RUNS; stack_stop_s likewise for `stop()`. Every run is a fresh
set of processes on a free port with its own key prefix.
"""

from __future__ import annotations

import io
import statistics
import time
import uuid

from bench.common import record
from services.launcher.stack import load_stack
from services.launcher.supervisor import Launcher, LaunchOptions

RUNS = 3


def one_start() -> tuple[float, float]:
    launcher = Launcher(
        load_stack(),
        LaunchOptions(
            key_prefix="b" + uuid.uuid4().hex[:8], router_listen="tcp/127.0.0.1:0", log_format="quiet"
        ),
        out=io.StringIO(),
    )
    t0 = time.perf_counter()
    try:
        launcher.start()
        up = time.perf_counter() - t0
    finally:
        t1 = time.perf_counter()
        launcher.stop()
    return up, time.perf_counter() - t1


def main() -> None:
    runs = [one_start() for _ in range(RUNS)]
    record(
        {
            "stack_start_s": (
                statistics.median(r[0] for r in runs),
                f"s (median of {RUNS}, every service healthy)",
            ),
            "stack_stop_s": (statistics.median(r[1] for r in runs), f"s (median of {RUNS})"),
        }
    )


if __name__ == "__main__":
    main()
