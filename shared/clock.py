"""One clock abstraction for every service: the wall clock, or sim time driven by `sim/clock`.

Nothing else in the repo reads `time.time()`. Durations measured for metrics (how long a model
took to answer) use `perf_ns()`, which is always wall time. Watchdogs that must measure wall
time whatever the service's clock (the MPC's stale-state watchdog runs on sim time's service)
take a `MonotonicClock`, injected so a test can pass a `ManualClock`.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


def wall_ns() -> int:
    """Wall-clock epoch time in ns (for stamps that must be comparable across hosts)."""
    return time.time_ns()


def perf_ns() -> int:
    """Monotonic wall time in ns, for measuring durations."""
    return time.perf_counter_ns()


class Clock(Protocol):
    """What a service needs from time: now, and waiting until a time on the same clock."""

    def now_ns(self) -> int: ...

    def sleep_until_ns(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        """Block until now_ns() >= t_ns; False if `stop` was set first."""
        ...

    def is_sim(self) -> bool: ...


class WallClock:
    """Real time. `now_ns` is epoch time; waits use the monotonic clock so NTP steps do not stall them."""

    def now_ns(self) -> int:
        return time.time_ns()

    def sleep_until_ns(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        delay_s = (t_ns - time.time_ns()) / 1e9
        if delay_s <= 0:
            return not (stop and stop.is_set())
        if stop is None:
            time.sleep(delay_s)
            return True
        return not stop.wait(delay_s)

    def sleep_s(self, dt_s: float, stop: threading.Event | None = None) -> bool:
        return self.sleep_until_ns(self.now_ns() + int(dt_s * 1e9), stop)

    def is_sim(self) -> bool:
        return False


class MonotonicClock:
    """Monotonic wall time in ns: what a wall-clock watchdog measures ages on.

    Inject it (tests inject a fake): a watchdog that reads the wall clock directly trips when a
    loaded machine delays the test, not the system under test.
    """

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        delay_s = (t_ns - time.monotonic_ns()) / 1e9
        if delay_s <= 0:
            return not (stop and stop.is_set())
        if stop is None:
            time.sleep(delay_s)
            return True
        return not stop.wait(delay_s)

    def is_sim(self) -> bool:
        return False


class ManualClock:
    """A clock that moves only when told to (`advance_s`): for tests of watchdogs and timeouts."""

    def __init__(self, start_ns: int = 1_000_000_000) -> None:
        self.t_ns = start_ns

    def now_ns(self) -> int:
        return self.t_ns

    def advance_s(self, dt_s: float) -> None:
        self.t_ns += int(round(dt_s * 1e9))

    def sleep_until_ns(self, t_ns: int, stop: threading.Event | None = None) -> bool:
        self.t_ns = max(self.t_ns, t_ns)
        return not (stop and stop.is_set())

    def is_sim(self) -> bool:
        return False


class SimClock:
    """Sim time, advanced by `update()` (fed from `sim/clock` by the runtime, or by a test)."""

    def __init__(self, start_ns: int = 0) -> None:
        self._now_ns = start_ns
        self._cond = threading.Condition()

    def update(self, sim_ns: int) -> None:
        with self._cond:
            if sim_ns < self._now_ns:
                return  # a late or reordered clock sample never moves time backwards
            self._now_ns = sim_ns
            self._cond.notify_all()

    def advance(self, dt_ns: int) -> None:
        self.update(self._now_ns + dt_ns)

    def now_ns(self) -> int:
        return self._now_ns

    def sleep_until_ns(
        self, t_ns: int, stop: threading.Event | None = None, wall_timeout_s: float | None = None
    ) -> bool:
        deadline = None if wall_timeout_s is None else time.monotonic() + wall_timeout_s
        with self._cond:
            while self._now_ns < t_ns:
                if stop is not None and stop.is_set():
                    return False
                if deadline is not None and time.monotonic() >= deadline:
                    return False
                # Bounded waits so a stop request is seen even if the simulator is gone.
                self._cond.wait(0.05)
        return not (stop and stop.is_set())

    def sleep_s(self, dt_s: float, stop: threading.Event | None = None) -> bool:
        return self.sleep_until_ns(self.now_ns() + int(dt_s * 1e9), stop)

    def is_sim(self) -> bool:
        return True
