"""The link emulator service: step logic on a MemoryBus with a sim clock, then as a real process
bridging two separate Zenoh routers (vehicle side and shore side)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from services.link_emu.profiles import load_profile
from services.link_emu.service import LinkEmu, LinkEmuConfig
from shared import keys
from shared.bus import MemoryBus, ZenohBus
from shared.clock import SimClock
from shared.config import ConfigError
from shared.messages import LinkState, NavState, Plan, PlanCompact, PlanRequest, SubTask, SubTaskSpec
from shared.mission_spec import TargetRef
from shared.wire import decode, encode
from tests.support import Router, bus_config, metric_value, start_router, start_service

MS = 1_000_000
REQ = PlanRequest(
    request_id=3,
    mission="Go to the farthest pillar while avoiding the middle one.",
    snapshot=bytes(range(256)) * 2,
    snapshot_width=32,
    snapshot_height=24,
)
PLAN = Plan(
    request_id=3, mission=REQ.mission, sub_tasks=(SubTask(instruction="turn right", done_when="pillar seen"),)
)


def make(bus: MemoryBus, clock: SimClock, **kw: object) -> LinkEmu:
    cfg = LinkEmuConfig(clock="sim", **kw)  # type: ignore[arg-type]
    return LinkEmu(cfg, bus, clock, shore_bus=bus)


def raw_on(bus: MemoryBus, topic: keys.Topic) -> list[bytes]:  # type: ignore[type-arg]
    key = bus.key(topic)
    return [d for k, d in bus.sent if k == key]


def test_plan_request_crosses_after_the_profiles_delay_in_sim_time(tmp_path: Path) -> None:
    m64 = tmp_path / "m64_lossless.toml"  # the M64 preset without its 5 % packet loss
    m64.write_text('base = "acoustic_m64"\n[loss]\nkind = "none"\n')
    bus, clock = MemoryBus(), SimClock()
    emu = make(bus, clock, surfacing="never", underwater_profile=str(m64))
    p = load_profile(str(m64))
    data = encode(REQ)
    bus.publish_raw(bus.key(keys.UPLINK_PLAN_REQUEST), data)
    emu.poll()
    lo, _, hi = p.expected_latency_s("up", len(data))
    assert lo > 60  # ~700 B at 64 bit/s: what the bit rate says, about 90 s
    clock.update(int(lo * 1e9) - MS)
    emu.poll()
    assert raw_on(bus, keys.SHORE_PLAN_REQUEST) == []
    state = bus.sent_on(keys.LINK_STATE)[-1]
    assert state.profile == "m64_lossless" and state.up_queue_depth == 1 and state.bytes_in_flight > 0
    clock.update(int(hi * 1e9) + MS)
    emu.poll()
    assert raw_on(bus, keys.SHORE_PLAN_REQUEST) == [data]  # byte-exact, once


def test_same_seed_same_timings_through_the_service() -> None:
    def run(seed: int) -> list[int]:
        bus, clock = MemoryBus(), SimClock()
        emu = make(bus, clock, surfacing="never", underwater_profile="acoustic_psk_mid", seed=seed)
        arrivals = []
        for i in range(40):
            bus.publish_raw(
                bus.key(keys.UPLINK_PLAN_REQUEST),
                encode(PlanRequest(stamp_ns=i * 1000 * MS, request_id=i, mission="m" * (50 + 20 * i))),
            )
        for t in range(0, 400_000, 100):
            clock.update(t * MS)
            if emu.poll():
                arrivals.append(t)
        return arrivals

    assert run(1) == run(1)


def test_surface_window_opens_the_link_and_garbage_is_counted() -> None:
    bus, clock = MemoryBus(), SimClock()
    emu = make(bus, clock, surfacing="schedule", surface_windows_s=((10.0, 20.0),), underwater_profile="none")
    bus.publish_raw(bus.key(keys.UPLINK_PLAN_REQUEST), b"\xc1 not msgpack")
    bus.publish_raw(bus.key_of("uvla/{v}/uplink/unknown_kind"), encode(REQ))
    bus.publish_raw(bus.key(keys.UPLINK_PLAN_REQUEST), encode(REQ))
    clock.update(9_000 * MS)
    emu.poll()
    assert raw_on(bus, keys.SHORE_PLAN_REQUEST) == []
    s = bus.sent_on(keys.LINK_STATE)[-1]
    assert (s.profile, s.surfaced, s.up_queue_depth, s.dropped_total) == ("none", False, 1, 2)
    assert s.next_window_s == pytest.approx(1.0)
    clock.update(10_050 * MS)
    emu.poll()
    assert raw_on(bus, keys.SHORE_PLAN_REQUEST) == [encode(REQ)]
    assert bus.sent_on(keys.LINK_STATE)[-1].surfaced
    assert bus.rejected == 2


def test_down_policy_drop_and_depth_surfacing() -> None:
    bus, clock = MemoryBus(), SimClock()
    emu = make(
        bus, clock, surfacing="depth", underwater_profile="none", down_policy="drop", surface_depth_m=0.3
    )
    nav = dict(
        seq=0,
        position_ned_m=(0.0, 0.0, 1.5),
        euler_rad=(0.0, 0.0, 0.0),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
    )
    bus.publish(keys.NAV_STATE, NavState(depth_m=1.5, **nav))  # type: ignore[arg-type]
    bus.publish_raw(bus.key(keys.UPLINK_PLAN_REQUEST), encode(REQ))
    emu.poll()
    assert emu.link_state(0).dropped_total == 1 and emu.shaper.queue_depth("up") == 0
    bus.publish(keys.NAV_STATE, NavState(depth_m=0.1, **nav))  # type: ignore[arg-type]
    emu.poll()
    assert emu.surfaced and emu.shaper.profile.name == "surface_wifi"
    bus.publish_raw(bus.key(keys.SHORE_PLAN), encode(PLAN))
    clock.update(50 * MS)
    emu.poll()
    assert raw_on(bus, keys.DOWNLINK_PLAN) == [encode(PLAN)]


def test_bad_profile_is_a_config_error(tmp_path: Path) -> None:
    bad = tmp_path / "neg.toml"
    bad.write_text('name = "neg"\nup_rate_bps = -1.0\n')
    with pytest.raises(ConfigError, match="up_rate_bps"):
        make(MemoryBus(), SimClock(), underwater_profile=str(bad))
    with pytest.raises(ConfigError, match="surface_windows_s"):
        LinkEmuConfig(surfacing="schedule")


# --- real processes, real routers ----------------------------------------------------------------


@pytest.fixture
def shore_router() -> Router:
    r = start_router()
    yield r  # type: ignore[misc]
    r.stop()


def shore_args(router: Router, prefix: str) -> list[str]:
    return [
        "--set",
        f'shore_bus={{connect = ["{router.endpoint}"], key_prefix = "{prefix}", vehicle_id = "auv0"}}',
    ]


@pytest.mark.integration
def test_two_routers_plan_request_up_and_plan_down(
    router: Router, shore_router: Router, prefix: str, tmp_path: Path
) -> None:
    prof = tmp_path / "modem.toml"  # psk_high without loss, ARQ or jitter: exact delays
    prof.write_text('base = "acoustic_psk_high"\njitter_s = 0.0\nretransmit_max = 0\n[loss]\nkind = "none"\n')
    sp = start_service(
        "services.link_emu",
        router,
        prefix,
        tmp_path,
        args=[
            *shore_args(shore_router, prefix),
            "--set",
            f'underwater_profile="{prof}"',
            "--set",
            'surfacing="never"',
        ],
    )
    p = load_profile(str(prof))
    try:
        with (
            ZenohBus.open(bus_config(router, prefix)) as vbus,
            ZenohBus.open(bus_config(shore_router, prefix)) as sbus,
        ):
            at_shore = sbus.subscribe_raw(sbus.key(keys.SHORE_PLAN_REQUEST))
            at_vehicle = vbus.subscribe_raw(vbus.key(keys.DOWNLINK_PLAN))
            states = vbus.subscribe(keys.LINK_STATE)
            # The shore cannot read the vehicle's camera (or anything but the link's routes).
            spy = sbus.subscribe_raw(sbus.key_of("**"))
            time.sleep(0.5)
            vbus.publish_raw(vbus.key(keys.CAMERA_RAW), b"a camera frame")
            data = encode(REQ)
            t0 = time.monotonic()
            vbus.publish_raw(vbus.key(keys.UPLINK_PLAN_REQUEST), data)
            got = at_shore.wait(15.0)
            up_s = time.monotonic() - t0
            assert got is not None and got[1] == data and decode(PlanRequest, got[1]) == REQ
            expect_up = p.expected_latency_s("up", len(data))[0]
            assert expect_up - 0.005 <= up_s <= expect_up + 0.3, (up_s, expect_up)
            reply = encode(PLAN)
            t1 = time.monotonic()
            sbus.publish_raw(sbus.key(keys.SHORE_PLAN), reply)
            back = at_vehicle.wait(15.0)
            down_s = time.monotonic() - t1
            assert back is not None and back[1] == reply
            # Half-duplex: the reply waits for the turnaround after the request's last fragment arrived.
            expect_down = p.expected_latency_s("down", len(reply))[0]
            assert expect_down - 0.005 <= down_s <= expect_down + 0.3 + p.turnaround_s, (down_s, expect_down)
            state = states.wait(2.0)
            assert isinstance(state, LinkState) and state.profile == "modem" and not state.surfaced
            seen = {k for k, _ in iter(spy.take, None)}
            # What crossed, and the link's own state (the shore picks its plan's form by it); no camera frame.
            assert seen <= {
                sbus.key(keys.SHORE_PLAN_REQUEST),
                sbus.key(keys.SHORE_PLAN),
                sbus.key(keys.SHORE_LINK_STATE),
            }, seen
        text = sp.metrics()
        assert metric_value(text, "uvla_link_messages_total", direction="up", outcome="delivered") == 1
        assert metric_value(text, "uvla_link_messages_total", direction="down", outcome="delivered") == 1
        assert metric_value(text, "uvla_link_bytes_total", direction="up", outcome="delivered") == len(data)
    finally:
        assert sp.stop() == 0


@pytest.mark.integration
def test_two_routers_nothing_crosses_before_the_window_and_garbage_is_counted(
    router: Router, shore_router: Router, prefix: str, tmp_path: Path
) -> None:
    sp = start_service(
        "services.link_emu",
        router,
        prefix,
        tmp_path,
        args=[
            *shore_args(shore_router, prefix),
            "--set",
            'underwater_profile="none"',
            "--set",
            'surfacing="schedule"',
            "--set",
            "surface_windows_s=[[5.0, 600.0]]",
        ],
    )
    try:
        with (
            ZenohBus.open(bus_config(router, prefix)) as vbus,
            ZenohBus.open(bus_config(shore_router, prefix)) as sbus,
        ):
            at_shore = sbus.subscribe_raw(
                sbus.key_of(keys.SHORE_DOWNLINK_WILDCARD.replace("downlink", "uplink"))
            )
            states = vbus.subscribe(keys.LINK_STATE)
            time.sleep(0.5)
            vbus.publish_raw(vbus.key(keys.UPLINK_PLAN_REQUEST), b"\x93garbage")
            vbus.publish_raw(vbus.key_of("uvla/{v}/uplink/no/such/route"), encode(REQ))
            vbus.publish_raw(vbus.key(keys.UPLINK_TELEMETRY), encode(REQ))  # a PlanRequest is not Telemetry
            vbus.publish_raw(vbus.key(keys.UPLINK_PLAN_REQUEST), encode(REQ))
            time.sleep(1.0)
            state = states.wait(2.0)
            assert state is not None and state.profile == "none" and not state.surfaced
            assert state.up_queue_depth == 1 and state.dropped_total == 3
            assert state.next_window_s is not None and state.next_window_s > 0
            assert at_shore.take() is None  # nothing crossed while submerged on `none`
            got = at_shore.wait(10.0)
            assert got is not None and got[1] == encode(REQ)
            assert at_shore.wait(0.5) is None  # and only that one
        text = sp.metrics()
        assert metric_value(text, "uvla_link_dropped_total", direction="up", reason="undecodable") == 2
        assert metric_value(text, "uvla_link_dropped_total", direction="up", reason="no_route") == 1
        assert metric_value(text, "uvla_link_messages_total", direction="up", outcome="delivered") == 1
        assert metric_value(text, "uvla_link_messages_total", direction="up", outcome="offered") == 4
        assert metric_value(text, "uvla_link_messages_total", direction="up", outcome="dropped") == 3
        assert metric_value(text, "uvla_link_queue_depth", direction="up") == 0
    finally:
        assert sp.stop() == 0


@pytest.mark.integration
def test_bad_profile_file_exits_with_config_error(router: Router, prefix: str, tmp_path: Path) -> None:
    import subprocess
    import sys

    from tests.support import REPO, service_args

    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\nup_rate_bps = 100.0\nwarp = 1\n')
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.link_emu",
            *service_args(router, prefix),
            "--set",
            f'underwater_profile="{bad}"',
        ],
        cwd=REPO,
        capture_output=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert b"warp" in out.stderr + out.stdout


def test_the_link_state_goes_to_both_sides_with_its_form_and_budget_and_compact_plans_cross() -> None:
    bus, clock = MemoryBus(), SimClock()
    emu = make(
        bus, clock, surfacing="schedule", surface_windows_s=((0.0, 5.0),), underwater_profile="acoustic_fsk80"
    )
    emu.poll()
    vehicle, shore = bus.sent_on(keys.LINK_STATE)[-1], bus.sent_on(keys.SHORE_LINK_STATE)[-1]
    assert vehicle == shore and shore.wide and shore.profile == "surface_wifi"
    clock.update(5 * 1_000 * MS)
    emu.poll()
    shore = bus.sent_on(keys.SHORE_LINK_STATE)[-1]
    fsk = load_profile("acoustic_fsk80")
    assert not shore.wide and shore.profile == "acoustic_fsk80" and shore.down == fsk.budget("down")
    # The compact plan (two 32 B frames) crosses in the time its budget says, byte-exact.
    specs = (
        SubTaskSpec(
            action="approach", target=TargetRef(kind="buoy", colour="orange"), done="close", distance_cm=60
        ),
    )
    data = encode(PlanCompact(stamp_ns=clock.now_ns(), request_id=1, mission_digest=7, sub_tasks=specs))
    bus.publish_raw(bus.key(keys.SHORE_PLAN_COMPACT), data)
    emu.poll()
    lo, _, hi = fsk.expected_latency_s("down", len(data))
    clock.update(clock.now_ns() + int(lo * 1e9) - MS)
    emu.poll()
    assert raw_on(bus, keys.DOWNLINK_PLAN_COMPACT) == []
    clock.update(clock.now_ns() + int((hi - lo) * 1e9) + 2 * MS)
    emu.poll()
    assert raw_on(bus, keys.DOWNLINK_PLAN_COMPACT) == [data]
