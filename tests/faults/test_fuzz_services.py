"""Fuzzing every service's input path: random bytes, truncations, wrong types, extreme and
non-finite values on every key a service reads. A service never raises, and every sample that is
not a valid message is counted as a rejection.

Budget: HYPOTHESIS_PROFILE=ci (default, CI) or =long (`make test-fuzz`, 20x the examples).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.camera.service import Camera, CameraConfig
from services.cerebellum.service import Cerebellum, CerebellumConfig
from services.enhance.service import EnhanceConfig, EnhanceService
from services.link_emu.service import LinkEmu, LinkEmuConfig
from services.mpc.service import MpcConfig, MpcService
from services.recorder.service import Recorder, RecorderConfig
from services.sim.service import SimConfig, SimService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock, WallClock
from shared.wire import DecodeError, decode
from tests.strategies import wire_garbage

settings.register_profile("ci", max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
settings.register_profile("long", max_examples=500, deadline=None, suppress_health_check=list(HealthCheck))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

Factory = Callable[[MemoryBus, Path], Any]


def _cfg_dir(tmp: Path) -> str:
    return str(tmp / "rec")


SERVICES: dict[str, tuple[Factory, tuple[keys.Topic[Any], ...]]] = {
    "sim": (
        lambda b, t: SimService(SimConfig(mode="lockstep", wait_for_camera=True), b, WallClock()),
        (keys.THRUSTERS_CMD, keys.SIM_HOLD, keys.DECISION, keys.CAMERA_RAW),
    ),
    "camera": (lambda b, t: Camera(CameraConfig(), b, SimClock()), (keys.NAV_STATE,)),
    "enhance": (lambda b, t: EnhanceService(EnhanceConfig(), b, SimClock()), (keys.CAMERA_RAW,)),
    "mpc": (
        lambda b, t: MpcService(MpcConfig(), b, SimClock()),
        (keys.NAV_STATE, keys.MOTION_CMD, keys.SIM_CLOCK),
    ),
    "cerebellum": (
        lambda b, t: Cerebellum(CerebellumConfig(), b, SimClock()),
        (
            keys.MISSION,
            keys.DOWNLINK_MISSION,
            keys.DOWNLINK_PLAN,
            keys.CAMERA_ENHANCED,
            keys.NAV_STATE,
            keys.MOTION_STATUS,
            keys.SIM_CLOCK,
        ),
    ),
    "brain_gateway": (
        lambda b, t: BrainGateway(BrainGatewayConfig(), b, SimClock()),
        (keys.SHORE_PLAN_REQUEST,),
    ),
    "link_emu": (
        lambda b, t: LinkEmu(LinkEmuConfig(), b, SimClock(), shore_bus=b),
        (keys.UPLINK_PLAN_REQUEST, keys.UPLINK_TELEMETRY, keys.SHORE_PLAN, keys.SHORE_MISSION),
    ),
    "recorder": (
        lambda b, t: Recorder(RecorderConfig(out_dir=_cfg_dir(t), name="fuzz"), b, SimClock()),
        (keys.NAV_STATE, keys.DECISION, keys.CAMERA_RAW, keys.SHORE_PLAN),
    ),
}


def _poll(svc: Any) -> None:
    step = getattr(svc, "poll", None) or svc.step
    step()


@pytest.mark.parametrize("name", list(SERVICES))
def test_garbage_never_crashes_a_service_and_is_counted(name: str, tmp_path: Path) -> None:
    factory, inputs = SERVICES[name]
    bus = MemoryBus()
    svc = factory(bus, tmp_path)
    try:
        _poll(svc)

        @given(topic=st.sampled_from(inputs), data=st.data())
        def check(topic: keys.Topic[Any], data: st.DataObject) -> None:
            payload = data.draw(wire_garbage(topic.msg))
            try:
                decode(topic.msg, payload)
                valid = True
            except DecodeError:
                valid = False
            before = bus.rejected
            bus.publish_raw(bus.key(topic), payload)
            _poll(svc)
            if not valid:
                assert bus.rejected > before, f"{name}: an invalid {topic.msg.__name__} was not counted"

        check()
    finally:
        close = getattr(svc, "close", None)
        if close:
            close()
