"""Device facts (shared/ping360.py), the fan's geometry and picture (shared/sonar_fan.py), and the
simulated sonar's schedule (services/sonar/scan.py): reproducible whatever the scheduling."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.sonar.config import ScanConfig, SonarConfig, parse_source
from services.sonar.scan import FanPublisher, Scan, SimulatedSonar
from shared.config import ConfigError, build
from shared.frames import decode_image
from shared.messages import NavState
from shared.ping360 import (
    Ping360Error,
    PingSettings,
    ScanPattern,
    SonarMount,
    auto_transmit_duration_us,
    grad_to_rad,
)
from shared.scenario import load_scenario
from shared.sonar_fan import FanAccumulator, FanGeometry, parse_description, ring_step_m
from shared.sonar_physics import SonarScene


def nav(seq: int, step_ns: int = 20_000_000, yaw: float = 0.0, x: float = 0.0) -> NavState:
    return NavState(
        stamp_ns=seq * step_ns,
        seq=seq,
        position_ned_m=(x, 0.0, 1.5),
        euler_rad=(0.0, 0.0, yaw),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


# --- device facts -------------------------------------------------------------------------------


def test_settings_for_a_range_follow_ping_viewer() -> None:
    s = PingSettings.for_range(10.0)
    assert s.number_of_samples == 1200 and s.sample_period_ticks == 444
    assert s.range_m() == pytest.approx(10.0, abs=0.02)
    assert PingSettings.for_range(2.0).transmit_duration_us == 11  # ping-viewer's default at its default 2 m
    # Short range: the sample period would fall under 80 ticks, so fewer samples.
    short = PingSettings.for_range(1.0)
    assert short.sample_period_ticks >= 80 and short.number_of_samples < 1200
    assert short.range_m() == pytest.approx(1.0, abs=0.01)
    assert (
        auto_transmit_duration_us(50.0, 2222) == 267
        and PingSettings.for_range(60.0).applied_transmit_us() <= 500
    )
    for bad in (
        {"gain": 3},
        {"number_of_samples": 1201},
        {"sample_period_ticks": 79},
        {"transmit_frequency_khz": 400},
    ):
        with pytest.raises(Ping360Error):
            PingSettings(**bad)  # type: ignore[arg-type]


def test_scan_patterns_sweep_a_sector_and_wrap_a_turn() -> None:
    sector = ScanPattern(start_grad=300, stop_grad=100, step_grad=2)
    angles = [sector.angle(n) for n in range(205)]
    assert (
        angles[0] == 300
        and angles[50] == 0
        and angles[100] == 100
        and angles[101] == 98
        and angles[200] == 300
    )
    assert sector.sweep_pings() == 100
    turn = ScanPattern(start_grad=0, stop_grad=0, step_grad=4, mode="wrap")
    assert [turn.angle(n) for n in (0, 1, 99, 100)] == [0, 4, 396, 0]
    with pytest.raises(Ping360Error):
        ScanPattern(step_grad=11)


def test_mount_turns_head_angles_into_body_bearings() -> None:
    m = SonarMount()
    assert m.bearing_rad(0) == 0.0 and m.bearing_rad(100) == pytest.approx(math.pi / 2)
    assert m.bearing_rad(300) == pytest.approx(-math.pi / 2) and m.angle_grad(-90.0) == 300
    upside_down = SonarMount(head_offset_grad=200, reversed=True)
    assert upside_down.bearing_rad(200) == 0.0 and upside_down.bearing_rad(100) == pytest.approx(math.pi / 2)
    assert upside_down.angle_grad(90.0) == 100


def test_config_names_the_bad_key() -> None:
    with pytest.raises(ConfigError, match="step_grad"):
        build(SonarConfig, {"scan": {"step_grad": 0}})
    with pytest.raises(ConfigError, match="source"):
        build(SonarConfig, {"source": "tcp:1.2.3.4"})
    with pytest.raises(ConfigError, match="head_offset_grad"):
        build(SonarConfig, {"mount": {"head_offset_grad": 400}})
    assert parse_source("udp:192.168.2.2:12345") == ("udp", "192.168.2.2", 12345)
    assert parse_source("serial:/dev/ttyUSB0") == ("serial", "/dev/ttyUSB0", 115200)
    full = ScanConfig(start_deg=-180.0, stop_deg=180.0)
    assert full.full_turn and full.pattern(SonarMount()).mode == "wrap" and full.half_sector_rad == math.pi


# --- the fan ------------------------------------------------------------------------------------


def test_fan_geometry_round_trips_and_is_described_in_one_line() -> None:
    g = FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2, width_px=320)
    assert g.height_px == 160 and g.behind_m == 0.0
    u, v = g.pixel_of(5.0, math.radians(30.0))
    r, b = g.polar_of(u, v)
    assert float(r) == pytest.approx(5.0) and float(b) == pytest.approx(math.radians(30.0))
    text = f"The second image is the {g.describe()}."
    back = parse_description(text, 320)
    assert back == g and parse_description("no fan here", 320) is None
    assert FanGeometry(range_m=10.0, half_sector_rad=math.pi).height_px == 320
    assert ring_step_m(10.0) == 2.0 and ring_step_m(25.0) == 5.0 and ring_step_m(3.0) == 1.0


def grey_at(g: FanGeometry, img: np.ndarray, range_m: float, bearing_deg: float) -> int:
    """The brightest grey within a pixel of a range and body bearing in a fan picture."""
    u, v = g.pixel_of(range_m, math.radians(bearing_deg))
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return int(
        grey[
            int(round(float(v))) - 1 : int(round(float(v))) + 2,
            int(round(float(u))) - 1 : int(round(float(u))) + 2,
        ].max()
    )


def test_a_ping_lands_where_it_was_heard_and_turns_with_the_vehicle() -> None:
    g = FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2, width_px=320)
    acc = FanAccumulator(g, max_age_s=5.0)
    data = np.zeros(1200, np.uint8)
    data[int(5.0 / 10.0 * 1200)] = 250  # one bright sample at 5 m (between the rings at 4 and 6 m)

    def at(img: np.ndarray, bearing_deg: float) -> int:
        return grey_at(g, img, 5.0, bearing_deg)

    acc.add(math.radians(30.0), grad_to_rad(2), data, 10.0, stamp_ns=0)
    img = acc.render(0.0, now_ns=0)
    assert at(img, 30.0) == 250 and at(img, 10.0) < 100
    # The vehicle turned 20 deg to starboard: the echo is now 10 deg off its bow.
    turned = acc.render(math.radians(20.0), now_ns=0)
    assert at(turned, 10.0) == 250 and at(turned, 30.0) < 100
    # Too old: faded out.
    assert at(acc.render(0.0, now_ns=int(6e9)), 30.0) < 100


def test_a_ping_is_drawn_from_where_it_was_taken_when_the_vehicle_has_moved_since() -> None:
    g = FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2, width_px=320)
    acc = FanAccumulator(g, max_age_s=5.0)
    data = np.zeros(1200, np.uint8)
    data[int(5.0 / 10.0 * 1200)] = 250  # an echo 5 m dead ahead of where the ping was taken

    def at(img: np.ndarray, range_m: float, bearing_deg: float) -> int:
        return grey_at(g, img, range_m, bearing_deg)

    acc.add(0.0, grad_to_rad(2), data, 10.0, stamp_ns=0, origin_ne_m=(0.0, 0.0))
    # 1.2 m further north: the echo is 3.8 m ahead, not 5.
    moved = acc.render(0.0, now_ns=0, position_ne_m=(1.2, 0.0))
    assert at(moved, 3.8, 0.0) == 250 and at(moved, 5.0, 0.0) < 100
    # 2 m to the west: the echo is now ahead and to starboard, at its true place.
    aside = acc.render(0.0, now_ns=0, position_ne_m=(0.0, -2.0))
    r, b = math.hypot(5.0, 2.0), math.degrees(math.atan2(2.0, 5.0))
    assert at(aside, r, b) == 250 and at(aside, 5.0, 0.0) < 100
    # Without a position the picture is the ping's as it came.
    assert at(acc.render(0.0, now_ns=0), 5.0, 0.0) == 250


def test_publisher_announces_when_the_next_picture_comes() -> None:
    sc = load_scenario("case_study")
    scan = Scan(PingSettings.for_range(10.0), ScanPattern(), SonarMount(), 1500.0)
    sim = SimulatedSonar(SonarScene(sc), scan, seed=0)
    pub = FanPublisher(FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2), 8, 10.0, 80, scan.duration_ns)
    images = []
    for k in range(120):
        for p in sim.on_state(nav(k)):
            img = pub.add(p)
            if img is not None:
                images.append((img, p))
    assert len(images) >= 10
    for (img, _), (_nxt, nxt_ping) in zip(images, images[1:], strict=False):
        # The picture after this one is made on the first state at or after the time announced.
        assert nxt_ping.stamp_ns >= img.next_image_ns > nxt_ping.stamp_ns - 20_000_000
    pic = decode_image(images[-1][0].data)
    assert pic.shape == (160, 320, 3)
    # The middle pillar dead ahead (3.25 m) is bright in the picture.
    g = FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2)
    u, v = g.pixel_of(3.3, 0.0)
    grey = cv2.cvtColor(pic, cv2.COLOR_BGR2GRAY)
    assert grey[int(v) - 2 : int(v) + 3, int(u) - 2 : int(u) + 3].max() > 180


# --- the simulated device's timing ----------------------------------------------------------------


def _scan() -> tuple[SimulatedSonar, Scan]:
    scan = Scan(PingSettings.for_range(10.0), ScanPattern(), SonarMount(), 1500.0)
    return SimulatedSonar(SonarScene(load_scenario("case_study")), scan, seed=5), scan


def test_pings_keep_the_device_timing_and_say_when_the_next_is_due() -> None:
    sim, scan = _scan()
    pings = [p for k in range(200) for p in sim.on_state(nav(k))]
    d = scan.duration_ns
    assert d == pytest.approx(25.37e6, rel=0.01)
    assert len(pings) == 199 * 20_000_000 // d + 1
    for p in pings:
        assert p.seq * d <= p.stamp_ns < p.seq * d + 20_000_000  # taken on the first state at or after due
        assert p.next_ping_ns == (p.seq + 1) * d and p.state_seq == p.stamp_ns // 20_000_000
        assert len(p.data) == 1200 and p.pose_valid
    assert [p.angle_grad for p in pings[:3]] == [300, 302, 304]


def test_the_same_pings_whatever_states_the_sonar_happens_to_see() -> None:
    """Lockstep: the simulator waits at every state a ping is due; in between the sonar may see any
    subset of the states (a latest-only inbox). The pings must not depend on which it saw."""
    a, _ = _scan()
    every = [p for k in range(150) for p in a.on_state(nav(k, yaw=0.01 * k))]
    b, scan = _scan()
    due_states = {p.state_seq for p in every}
    rng = np.random.default_rng(0)
    seen = [k for k in range(150) if k in due_states or rng.random() < 0.3]
    some = [p for k in seen for p in b.on_state(nav(k, yaw=0.01 * k))]
    assert some == every
    # A re-sent state gives the same pings again; a restarted simulator restarts the scan.
    again = b.on_state(nav(seen[-1], yaw=0.01 * seen[-1]))
    assert again == [p for p in every if p.state_seq == seen[-1]]
    assert b.on_state(nav(0))[0].seq == 0


def test_several_pings_per_state_when_a_ping_is_short() -> None:
    scan = Scan(PingSettings.for_range(1.0), ScanPattern(step_grad=1), SonarMount(), 1500.0)
    sim = SimulatedSonar(SonarScene(load_scenario("case_study")), scan, seed=0)
    assert scan.duration_ns < 10_000_000
    batch = [sim.on_state(nav(k)) for k in range(5)]
    assert max(len(b) for b in batch) >= 2
    assert all(b[-1].next_ping_ns > k * 20_000_000 for k, b in enumerate(batch) if b)
