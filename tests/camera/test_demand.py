"""Lockstep on demand: the camera renders the frames decisions ask for and the recorder's, nothing else."""

from __future__ import annotations

from services.camera.service import Camera, CameraConfig
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.messages import CameraFrame, FrameRequest, NavState, SimClock


def nav(seq: int, x: float = 0.0) -> NavState:
    return NavState(
        stamp_ns=seq * 20_000_000,
        seq=seq,
        position_ned_m=(x, 0.0, 1.5),
        euler_rad=(0.0, 0.0, 0.01 * seq),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


def clock(step: int, paused: bool = False, mode: str = "lockstep") -> SimClock:
    return SimClock(stamp_ns=step * 20_000_000, step=step, mode=mode, paused=paused)  # type: ignore[arg-type]


def make(**kw: object) -> tuple[MemoryBus, Camera]:
    bus = MemoryBus()
    cam = Camera(
        CameraConfig(**{"width": 160, "height": 120, "max_render_width": 160, **kw}), bus, WallClock()
    )  # type: ignore[arg-type]
    return bus, cam


def run_steps(bus: MemoryBus, cam: Camera, steps: range) -> None:
    for k in steps:
        bus.publish(keys.SIM_CLOCK, clock(k))
        bus.publish(keys.NAV_STATE, nav(k, x=0.01 * k))
        cam.poll()


def frames(bus: MemoryBus) -> list[CameraFrame]:
    return bus.sent_on(keys.CAMERA_RAW)


def test_lockstep_renders_nothing_until_a_decision_asks() -> None:
    bus, cam = make()
    run_steps(bus, cam, range(0, 23))
    assert cam.on_demand and frames(bus) == []
    bus.publish(keys.CAMERA_REQUEST, FrameRequest(state_seq=20, max_state_seq=22))
    out = cam.poll()
    assert out is not None and out.state_seq == 20  # the last camera step, as a 10 Hz camera made it
    assert [f.state_seq for f in frames(bus)] == [20] and cam.rendered == 1


def test_the_recorders_frames_come_at_their_own_rate() -> None:
    bus, cam = make(record_frame_period_s=0.5)  # every 25 steps of 20 ms, on camera steps
    run_steps(bus, cam, range(0, 101))
    assert [f.state_seq for f in frames(bus)] == [0, 25, 50, 75, 100]


def test_a_requested_frame_is_rendered_once_and_sent_again_only_when_asked_again() -> None:
    bus, cam = make(record_frame_period_s=1.0)
    run_steps(bus, cam, range(0, 53))
    assert [f.state_seq for f in frames(bus)] == [0, 50]
    bus.publish(keys.CAMERA_REQUEST, FrameRequest(state_seq=50, max_state_seq=52))
    assert cam.poll() is None  # the recorder's frame of that step is already out
    bus.publish(keys.CAMERA_REQUEST, FrameRequest(state_seq=50, max_state_seq=52, attempt=1))
    again = cam.poll()
    assert again is not None and again.state_seq == 50
    assert [f.state_seq for f in frames(bus)] == [0, 50, 50] and cam.rendered == 2


def test_a_request_ahead_of_its_state_waits_for_it() -> None:
    bus, cam = make()
    run_steps(bus, cam, range(0, 4))
    bus.publish(keys.CAMERA_REQUEST, FrameRequest(state_seq=5, max_state_seq=6))
    assert cam.poll() is None
    run_steps(bus, cam, range(4, 7))
    assert [f.state_seq for f in frames(bus)] == [5]


def test_a_restarted_camera_renders_the_newest_state_that_still_counts() -> None:
    bus, cam = make()
    bus.publish(keys.SIM_CLOCK, clock(33, paused=True))
    bus.publish(keys.NAV_STATE, nav(33))  # the simulator re-sends the state it is held at
    cam.poll()
    bus.publish(keys.CAMERA_REQUEST, FrameRequest(state_seq=30, max_state_seq=33))
    out = cam.poll()
    assert out is not None and out.state_seq == 33


def test_real_time_still_renders_every_camera_step() -> None:
    bus, cam = make()
    for k in range(0, 16):
        bus.publish(keys.SIM_CLOCK, clock(k, mode="realtime"))
        bus.publish(keys.NAV_STATE, nav(k))
        cam.poll()
    assert not cam.on_demand
    assert [f.state_seq for f in frames(bus)] == [0, 5, 10, 15]


def test_every_mode_keeps_the_ten_hertz_camera_in_lockstep() -> None:
    bus, cam = make(lockstep_frames="every")
    run_steps(bus, cam, range(0, 11))
    assert [f.state_seq for f in frames(bus)] == [0, 5, 10]
