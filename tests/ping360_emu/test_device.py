"""The emulated Ping360's firmware side: requests framed by brping's own PingMessage in, brping's
parser on the replies; timing, NACKs, bad checksums and auto-transmit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from brping import PingMessage, PingParser, definitions

from services.ping360_emu.device import EmulatedPing360, Outgoing, Pose
from shared.ping360 import PingSettings, SonarMount, ping_duration_s
from shared.scenario import load_scenario
from shared.sonar_physics import SonarScene

SC = load_scenario("case_study")
POSE = Pose((0.0, 0.0, 1.5), (0.0, 0.0, 0.0))
S10 = PingSettings.for_range(10.0)


def emu() -> EmulatedPing360:
    return EmulatedPing360(SonarScene(SC), SonarMount(), seed=0)


def request(mid: int) -> bytes:
    m = PingMessage(definitions.COMMON_GENERAL_REQUEST)
    m.requested_id = mid
    return bytes(m.pack_msg_data())


def transducer(angle: int, s: PingSettings = S10, transmit: int = 1) -> bytes:
    m = PingMessage(definitions.PING360_TRANSDUCER)
    m.mode, m.gain_setting, m.angle = 1, s.gain, angle
    m.transmit_duration, m.sample_period, m.transmit_frequency = (
        s.transmit_duration_us,
        s.sample_period_ticks,
        s.transmit_frequency_khz,
    )
    m.number_of_samples, m.transmit, m.reserved = s.number_of_samples, transmit, 0
    return bytes(m.pack_msg_data())


def parse(out: list[Outgoing]) -> list[PingMessage]:
    parser = PingParser()
    msgs = []
    for o in out:
        for b in o.data:
            if parser.parse_byte(b) == PingParser.NEW_MESSAGE:
                msgs.append(parser.rx_msg)
    assert len(msgs) == len(out), "every reply is one frame brping parses with a good checksum"
    return msgs


def test_it_introduces_itself_as_brping_asks() -> None:
    e = emu()
    out = e.feed(
        request(definitions.COMMON_PROTOCOL_VERSION)
        + request(definitions.COMMON_DEVICE_INFORMATION)
        + request(definitions.PING360_DEVICE_DATA),
        0,
        POSE,
    )
    pv, info, data = parse(out)
    assert (pv.version_major, pv.version_minor) == (1, 0)
    assert info.device_type == 2 and info.src_device_id == 2
    assert (
        data.message_id == definitions.PING360_DEVICE_DATA and len(data.data) == 0 and data.data_length == 0
    )
    assert all(o.due_ns == 0 for o in out)


def test_a_ping_comes_back_after_the_motor_and_the_echo_time_with_the_physics_samples() -> None:
    e = emu()
    (reply,) = e.feed(transducer(20), 1_000, POSE)
    (msg,) = parse([reply])
    assert msg.message_id == definitions.PING360_DEVICE_DATA and msg.angle == 20
    assert (msg.number_of_samples, msg.sample_period, msg.transmit_frequency) == (1200, 444, 750)
    assert reply.due_ns == 1_000 + round(ping_duration_s(S10, 20) * 1e9)  # 20 gradians from 0
    expected = SonarScene(SC).ping(
        POSE.position_ned_m,
        POSE.euler_rad,
        SonarMount().bearing_rad(20),
        S10,
        seed=0,
        index=0,
        mount_frd_m=SonarMount().position_frd_m,
    )
    assert bytes(msg.data) == expected.tobytes()
    # The next request waits for the head: it starts when the first ping is over.
    (second,) = e.feed(transducer(22), 2_000, POSE)
    assert second.due_ns == reply.due_ns + round(ping_duration_s(S10, 2) * 1e9)


def test_out_of_range_settings_are_nacked_and_bad_frames_dropped() -> None:
    e = emu()
    m = PingMessage(definitions.PING360_TRANSDUCER)
    m.mode, m.gain_setting, m.angle, m.transmit_duration = 1, 1, 10, 20
    m.sample_period, m.transmit_frequency, m.number_of_samples, m.transmit = (
        40,
        750,
        1200,
        1,
    )  # 40 ticks: too short
    (nack,) = parse(e.feed(bytes(m.pack_msg_data()), 0, POSE))
    assert nack.message_id == definitions.COMMON_NACK and nack.nacked_id == definitions.PING360_TRANSDUCER
    assert b"sample_period" in bytes(nack.nack_message)
    frame = bytearray(transducer(10))
    frame[-1] ^= 0xFF  # checksum
    assert e.feed(bytes(frame), 0, POSE) == [] and e.bad_frames == 1
    (unknown,) = parse(e.feed(request(1234), 0, POSE))
    assert unknown.message_id == definitions.COMMON_NACK
    # A transmit=0 transducer only sets: device_data at once, no samples, the pulse within the firmware's limits.
    (setting,) = parse(e.feed(transducer(50, PingSettings(transmit_duration_us=900), transmit=0), 0, POSE))
    assert len(setting.data) == 0 and setting.transmit_duration <= 500 and e.pings == 0


def test_auto_transmit_streams_auto_device_data_until_motor_off() -> None:
    e = emu()
    m = PingMessage(definitions.PING360_AUTO_TRANSMIT)
    m.mode, m.gain_setting, m.transmit_duration, m.sample_period = (
        1,
        1,
        S10.transmit_duration_us,
        S10.sample_period_ticks,
    )
    m.transmit_frequency, m.number_of_samples = 750, 1200
    m.start_angle, m.stop_angle, m.num_steps, m.delay = 390, 10, 4, 2
    assert e.feed(bytes(m.pack_msg_data()), 0, POSE) == []
    got: list[Outgoing] = []
    t = 0
    while len(got) < 8:
        nxt = e.next_event_ns()
        assert nxt is not None
        t = max(t, nxt)
        got += e.advance(t, POSE)
    msgs = parse(got)
    assert all(x.message_id == definitions.PING360_AUTO_DEVICE_DATA for x in msgs)
    assert [x.angle for x in msgs] == [390, 394, 398, 2, 6, 10, 6, 2]  # back and forth over the sector
    assert (msgs[0].start_angle, msgs[0].stop_angle, msgs[0].num_steps, msgs[0].delay) == (390, 10, 4, 2)
    gaps = np.diff([o.due_ns for o in got])
    assert gaps.min() >= round(ping_duration_s(S10, 4) * 1e9) + 2_000_000 - 1
    stop = PingMessage(definitions.PING360_MOTOR_OFF)
    e.feed(bytes(stop.pack_msg_data()), t, POSE)
    assert e.next_event_ns() is None and e.advance(t + 10**9, POSE) == []


def test_the_bearing_follows_the_mount() -> None:
    # Mounted with the head's 200 pointing ahead (as ping-viewer displays a real head): angle 200 looks ahead.
    e = EmulatedPing360(SonarScene(SC), SonarMount(head_offset_grad=200), seed=0)
    (msg,) = parse(e.feed(transducer(200), 0, POSE))
    data = np.frombuffer(bytes(msg.data), np.uint8)
    i = int(3.25 / S10.bin_m())
    assert data[i - 10 : i + 10].max() > 200  # the middle pillar, dead ahead
    assert SonarMount(head_offset_grad=200).bearing_rad(300) == pytest.approx(math.pi / 2)
