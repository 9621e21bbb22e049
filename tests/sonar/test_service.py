"""The sonar service as a real process on a real router: the simulated source, and a Ping360 over
UDP through brping, where the device is the emulator process (ping360_emu) speaking the protocol."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from services.sonar.config import ImageConfig, SonarConfig
from services.sonar.service import SonarService
from shared import keys
from shared.bus import Inbox, MemoryBus, ZenohBus
from shared.clock import WallClock
from shared.frames import decode_image
from shared.messages import NavState, SonarImage, SonarPing
from shared.ping360 import PingSettings, SonarMount
from shared.scenario import load_scenario
from shared.sonar_physics import SonarScene
from tests.support import REPO, Router, bus_config, metric_value, start_router, start_service, unique_prefix

pytestmark = pytest.mark.integration
SC = load_scenario("case_study")


@pytest.fixture
def router() -> Iterator[Router]:
    r = start_router()
    yield r
    r.stop()


def nav(seq: int) -> NavState:
    return NavState(
        stamp_ns=seq * 20_000_000,
        seq=seq,
        position_ned_m=(0.0, 0.0, 1.5),
        euler_rad=(0.0, 0.0, 0.0),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


def collect(inbox: Inbox[SonarPing], n: int, timeout_s: float = 30.0) -> list[SonarPing]:
    out: list[SonarPing] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        p = inbox.wait(0.2)
        if p is not None:
            out.append(p)
    assert len(out) >= n, f"only {len(out)} pings of {n}"
    return out


def test_simulated_source_pings_on_the_states_and_draws_the_fan(router: Router, tmp_path: Path) -> None:
    prefix = unique_prefix()
    svc = start_service("services.sonar", router, prefix, tmp_path, ["--set", "image.every_pings=5"])
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            pings = bus.subscribe(keys.SONAR_PING)
            images: list[SonarImage] = []
            bus.on_message(keys.SONAR_IMAGE, images.append)
            k = 0
            deadline = time.monotonic() + 30.0
            while len(images) < 4 and time.monotonic() < deadline:
                bus.publish(keys.NAV_STATE, nav(k))
                k += 1
                time.sleep(0.01)
            got = pings.drain()
        assert len(images) >= 4, svc.log()[-2000:]
        assert got and all(len(p.data) == 1200 and p.source == "sim:case_study" for p in got)
        # Each ping says when the next is due, later and later; a ping taken late (its states dropped
        # as stale on a loaded machine) may find the next one already due, never an earlier one.
        got.sort(key=lambda p: p.seq)
        assert all(
            b.next_ping_ns > a.next_ping_ns and b.stamp_ns >= a.stamp_ns
            for a, b in zip(got, got[1:], strict=False)
        )
        img = decode_image(images[-1].data)
        assert img.shape == (160, 320, 3) and images[-1].description.startswith("sonar fan: 10.0 m range")
        assert metric_value(svc.metrics(), "uvla_sonar_pings_total", source="sim") >= len(got)
    finally:
        assert svc.stop() == 0


def test_the_service_cannot_tell_the_emulator_from_a_device(router: Router, tmp_path: Path) -> None:
    """source = udp:127.0.0.1:<port>: the brping path of a real Ethernet Ping360, with the emulator as the head.
    Every ping the service publishes carries the samples the emulated head computed for that angle,
    byte for byte across the protocol."""
    prefix = unique_prefix()
    port = free_port_udp()
    emu = start_service("services.ping360_emu", router, prefix, tmp_path, ["--set", f"port={port}"])
    sonar = None
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            pings = bus.subscribe(keys.SONAR_PING)
            sonar = start_service(
                "services.sonar",
                router,
                prefix,
                tmp_path,
                ["--set", f'source="udp:127.0.0.1:{port}"', "--set", "scan.range_m=8.0"],
            )
            got = collect(pings, 30)
        scene = SonarScene(SC)
        settings = PingSettings.for_range(8.0)
        mount = SonarMount()
        for p in got:
            assert p.source == f"ping360:udp:127.0.0.1:{port}" and not p.pose_valid
            assert (
                p.sample_period_ticks == settings.sample_period_ticks
                and len(p.data) == settings.number_of_samples
            )
            expected = scene.ping(
                SC.start.position_m,
                (0.0, 0.0, SC.start.yaw_rad),
                mount.bearing_rad(p.angle_grad),
                settings,
                seed=SC.seed,
                index=p.seq,
                mount_frd_m=mount.position_frd_m,
            )
            assert p.data == expected.tobytes(), p.seq
        assert [p.angle_grad for p in got[:3]] == [300, 302, 304] and got[0].bearing_rad == pytest.approx(
            -np.pi / 2
        )
        assert metric_value(emu.metrics(), "uvla_ping360_emu_messages_total", message="transducer") >= 30
        assert metric_value(sonar.metrics(), "uvla_sonar_pings_total", source="udp") >= 30
    finally:
        if sonar is not None:
            assert sonar.stop() == 0
        assert emu.stop() == 0


@pytest.mark.slow
def test_a_device_that_goes_silent_is_counted_and_taken_up_again(router: Router, tmp_path: Path) -> None:
    prefix = unique_prefix()
    port = free_port_udp()
    emu = start_service("services.ping360_emu", router, prefix, tmp_path, ["--set", f"port={port}"])
    sonar = start_service(
        "services.sonar",
        router,
        prefix,
        tmp_path,
        [
            "--set",
            f'source="udp:127.0.0.1:{port}"',
            "--set",
            "device.reply_timeout_s=0.3",
            "--set",
            "device.reconnect_after=2",
            "--set",
            "device.reconnect_wait_s=0.2",
        ],
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            pings = bus.subscribe(keys.SONAR_PING)
            collect(pings, 5)
            emu.kill()
            deadline = time.monotonic() + 20
            while metric_value(sonar.metrics(), "uvla_sonar_device_timeouts_total") < 2:
                assert time.monotonic() < deadline, sonar.log()[-2000:]
                time.sleep(0.2)
            assert sonar.proc.poll() is None  # still running, publishing nothing
            pings.drain()
            emu = start_service("services.ping360_emu", router, prefix, tmp_path, ["--set", f"port={port}"])
            assert len(collect(pings, 5)) >= 5
        assert "reopening the sonar device" in sonar.log()
    finally:
        assert sonar.stop() == 0
        emu.stop()


def test_a_bad_source_is_a_configuration_error() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "services.sonar", "--set", 'source="tcp:1.2.3.4:5"'],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "source" in r.stderr


def test_the_service_on_a_memory_bus_publishes_a_picture_every_n_pings() -> None:
    bus = MemoryBus()
    svc = SonarService(SonarConfig(image=ImageConfig(every_pings=4)), bus, WallClock())
    for k in range(60):
        bus.publish(keys.NAV_STATE, nav(k))
        svc.poll()
    expected = 1 + 59 * 20_000_000 // svc.scan.duration_ns  # ping n is due at n x 25.4 ms
    assert svc.pings == expected and svc.images == (expected + 3) // 4  # after ping 0, 4, 8, ...
    # A re-sent state: its pings again, not drawn twice.
    before = svc.pings
    bus.publish(keys.NAV_STATE, nav(59))
    again = svc.poll()
    assert again and svc.pings == before and svc.last_ping == again[-1]
    stop = threading.Event()
    stop.set()
    svc.run(stop)  # returns at once when stopped
    svc.close()


def free_port_udp() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
