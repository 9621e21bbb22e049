"""Scheduling priority for the services that close the control loop and decide, where permitted.

On a loaded machine a 50 Hz loop at normal priority misses periods: its wake-ups wait behind
CPU-bound neighbours. `raise_priority` moves every thread of the process (the main loop and
Zenoh's receive threads, which deliver the states and commands) to a real-time policy
(SCHED_FIFO or SCHED_RR) and, where that is not permitted, to a negative nice value. Each step
is logged: what was obtained, or why not (real-time scheduling needs CAP_SYS_NICE or an
RLIMIT_RTPRIO; docker: `cap_add: [SYS_NICE]`; systemd: `CPUSchedulingPolicy=fifo`). Threads
started later inherit the policy (these services start no processes), and the kernel's RT
throttling (sched_rt_runtime_us) still leaves the rest of the machine its share if one of them
ever spun.

Three tiers (deploy/local/*.toml): the control loop (sim, mpc, router) real-time at `fifo:10`;
the decision path (camera, enhance, cerebellum, the model server, the planner gateway) with
`policy = "nice"` at nice -10: ahead of background work at nice 0, behind the control loop,
and still under the fair scheduler, so a slow render or model call can never starve the machine;
everything else (recorder, adapters) at normal priority.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from shared.config import ConfigError

log = logging.getLogger("uvla.sched")

SchedPolicy = Literal["fifo", "rr", "nice"]  # nice: no real-time policy, only the nice value
HINT = "needs CAP_SYS_NICE (docker: cap_add SYS_NICE) or RLIMIT_RTPRIO / RLIMIT_NICE"


@dataclasses.dataclass(frozen=True, kw_only=True)
class SchedulingConfig:
    raise_priority: bool = False  # try the policy below, then the nice value
    policy: SchedPolicy = "fifo"  # fifo, rr: real time (nice as the fallback); nice: the nice value only
    rt_priority: int = 10  # 1..99 (SCHED_FIFO/RR); low: above every normal task, below the kernel's own
    nice: int = -10  # policy "nice", or the fallback without real-time permission: -20..19, lower runs first

    def __post_init__(self) -> None:
        if not 1 <= self.rt_priority <= 99:
            raise ConfigError("scheduling.rt_priority: must be in 1..99")
        if not -20 <= self.nice <= 19:
            raise ConfigError("scheduling.nice: must be in -20..19")


def _threads() -> list[int]:
    try:
        return sorted(int(p.name) for p in Path("/proc/self/task").iterdir())
    except OSError:
        return [0]  # no /proc: the calling thread only


def _apply(threads: list[int], set_one: Callable[[int], None]) -> int:
    """Apply to every thread; a thread that ended meanwhile is skipped. Raises OSError if not permitted."""
    done = 0
    for tid in threads:
        try:
            set_one(tid)
        except ProcessLookupError:
            continue
        done += 1
    return done


def raise_priority(cfg: SchedulingConfig, service: str) -> str:
    """Raise this process's threads as `cfg` says; returns what was obtained ("fifo:10", "nice:-10", "none")."""
    if not cfg.raise_priority:
        return "none"
    threads = _threads()
    rt_error = "not supported on this platform"
    if cfg.policy == "nice":
        rt_error = ""  # not asked for: the fair scheduler with a higher weight
    elif hasattr(os, "sched_setscheduler"):
        # Not SCHED_RESET_ON_FORK: the kernel applies it to new threads too, and Zenoh starts its link
        # threads lazily (a router's when the first client connects); they must inherit the policy.
        policy = os.SCHED_FIFO if cfg.policy == "fifo" else os.SCHED_RR
        param = os.sched_param(cfg.rt_priority)
        try:
            n = _apply(threads, lambda tid: os.sched_setscheduler(tid, policy, param))
        except OSError as e:
            rt_error = e.strerror or str(e)
        else:
            got = f"{cfg.policy}:{cfg.rt_priority}"
            log.info("scheduling priority raised", extra={"service": service, "policy": got, "threads": n})
            return got
    why = {"service": service, "hint": HINT, **({"realtime_error": rt_error} if rt_error else {})}
    try:
        n = _apply(threads, lambda tid: os.setpriority(os.PRIO_PROCESS, tid, cfg.nice))
    except OSError as e:
        why["nice_error"] = e.strerror or str(e)
        log.warning("cannot raise scheduling priority; running at normal priority", extra=why)
        return "none"
    got = f"nice:{cfg.nice}"
    if cfg.policy == "nice":
        log.info("scheduling priority raised", extra={"service": service, "policy": got, "threads": n})
        return got
    log.warning(
        "real-time scheduling not permitted; raised the nice value instead",
        extra={**why, "policy": got, "threads": n},
    )
    return got
