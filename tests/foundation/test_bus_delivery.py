"""Delivery is chosen per subscription: the topic's default, or what the subscriber asks for."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest

from shared import keys
from shared.bus import Bus, MemoryBus, ZenohBus
from shared.keys import Delivery
from shared.messages import MotionCmd, NavState
from tests.support import Router, bus_config


@pytest.fixture(params=["memory", "zenoh"])
def bus(request: pytest.FixtureRequest, router: Router, prefix: str) -> Iterator[Bus]:
    if request.param == "memory":
        yield MemoryBus()
    else:
        with ZenohBus.open(bus_config(router, prefix)) as b:
            yield b


def nav(seq: int) -> NavState:
    z = (0.0, 0.0, 0.0)
    return NavState(
        seq=seq,
        position_ned_m=z,
        euler_rad=z,
        velocity_body_mps=z,
        angular_velocity_body_radps=z,
        depth_m=0.0,
    )


def test_delivery_per_subscription(bus: Bus) -> None:
    latest = bus.subscribe(keys.NAV_STATE)  # the topic's default: latest only
    every = bus.subscribe(keys.NAV_STATE, delivery=Delivery.QUEUED)
    newest_cmd = bus.subscribe(keys.MOTION_CMD, delivery=Delivery.LATEST)  # a queued topic, latest-only here
    assert latest.latest_only and not every.latest_only and newest_cmd.latest_only
    # Ready when a probe gets through (a Zenoh subscription takes a moment to reach the router).
    end = time.monotonic() + 10
    bus.publish(keys.NAV_STATE, nav(0))
    while every.wait(0.2) is None:
        assert time.monotonic() < end, "no subscription reached within 10 s"
        bus.publish(keys.NAV_STATE, nav(0))
    for seq in range(1, 21):
        bus.publish(keys.NAV_STATE, nav(seq))
    for i in range(1, 6):
        bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=i, direction="forward", velocity="low"))
    seqs: list[int] = []
    while len(seqs) < 20 and (s := every.wait(10.0)) is not None:
        if s.seq:  # a late probe may still come in
            seqs.append(s.seq)
    assert seqs == list(range(1, 21))
    end = time.monotonic() + 10
    taken = 0
    while (c := newest_cmd.last()) is None or c.cmd_id != 5:
        assert newest_cmd.wait(max(0.0, end - time.monotonic())) is not None, "motion commands lost"
        taken += 1
    got = latest.take()
    assert got is not None and got.seq == 20 and latest.take() is None
    rest = newest_cmd.drain()  # what the loop above did not take: at most the newest was kept
    assert len(rest) <= 1 and all(c.cmd_id == 5 for c in rest) and newest_cmd.received == 5
    if isinstance(bus, MemoryBus):  # synchronous delivery: all five were in before anyone took one
        assert taken == 0 and len(rest) == 1


def test_a_subscription_that_does_not_wake_still_receives(bus: Bus) -> None:
    """wake=False: the message is in the inbox, but `activity` (what a service's loop waits on) stays clear."""
    quiet = bus.subscribe(keys.NAV_STATE, wake=False)
    end = time.monotonic() + 10
    seq = 0
    while quiet.last() is None:  # a Zenoh subscription takes a moment to reach the router
        assert time.monotonic() < end, "no subscription reached within 10 s"
        bus.publish(keys.NAV_STATE, nav(seq))
        seq += 1
        time.sleep(0.01)
    bus.activity.clear()
    bus.publish(keys.NAV_STATE, nav(1000))
    end = time.monotonic() + 10
    while (s := quiet.last()) is None or s.seq != 1000:
        assert time.monotonic() < end, "the message did not arrive within 10 s"
        time.sleep(0.01)
    assert not bus.activity.is_set()
    loud = bus.subscribe(keys.MOTION_CMD)
    assert not bus.wait_activity(0.05)
    end = time.monotonic() + 10
    while not bus.activity.is_set():  # a waking subscription sets it
        assert time.monotonic() < end, "activity was not set within 10 s"
        bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="low"))
        time.sleep(0.01)
    assert loud.last() is not None
