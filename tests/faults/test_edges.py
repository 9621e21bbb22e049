"""Inputs at the edges: each a clear error or a counted rejection, never a crash."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.enhance.service import EnhanceConfig, EnhanceService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock
from shared.messages import CameraFrame, Mission
from shared.scenario import ScenarioError, load_scenario
from shared.wire import EncodeError, encode
from tests.support import REPO

SERVICES = [
    "sim",
    "camera",
    "enhance",
    "mpc",
    "cerebellum",
    "brain_gateway",
    "heuristic_vlm",
    "link_emu",
    "recorder",
    "diag",
]


def test_a_100_kb_mission_is_refused_on_the_wire_and_counted() -> None:
    with pytest.raises(EncodeError, match="too_long"):
        encode(Mission(mission_id=1, text="x" * 100_000))
    bus = MemoryBus()
    inbox = bus.subscribe(keys.MISSION)
    import msgpack

    body = {
        "_s": Mission.SCHEMA,
        "_v": Mission.VERSION,
        "stamp_ns": 0,
        "mission_id": 1,
        "text": "x" * 100_000,
    }
    bus.publish_raw(bus.key(keys.MISSION), msgpack.packb(body))
    assert inbox.take() is None and bus.rejected == 1


def test_an_8000_by_8000_frame_is_a_counted_rejection() -> None:
    ok, jpg = cv2.imencode(".jpg", np.full((8000, 8000, 3), 90, np.uint8))
    assert ok
    bus = MemoryBus()
    svc = EnhanceService(EnhanceConfig(), bus, SimClock())
    out = bus.subscribe(keys.CAMERA_ENHANCED)
    bus.publish(keys.CAMERA_RAW, CameraFrame(seq=1, width=8000, height=8000, data=jpg.tobytes()))
    svc.poll()
    assert out.take() is None
    ok, small = cv2.imencode(".jpg", np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8))
    bus.publish(keys.CAMERA_RAW, CameraFrame(seq=2, width=320, height=240, data=small.tobytes()))
    svc.poll()
    frame = out.take()
    assert frame is not None and frame.seq == 2  # still working


def test_a_scenario_with_every_field_wrong_names_a_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = 3\nseed = "x"\n[tank]\nx_min_m = "a"\n[water]\nturbidity_ntu = -5\n'
        '[[objects]]\nid = ""\nkind = "tree"\n[success]\ngoal = "nothing"\ntime_limit_s = -1\n'
    )
    with pytest.raises(ScenarioError) as e:
        load_scenario(str(bad))
    assert str(bad) in str(e.value) and ":" in str(e.value)
    r = subprocess.run(
        [sys.executable, "-m", "services.sim", "--set", f'scenario="{bad}"'],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "scenario" in (r.stdout + r.stderr)


@pytest.mark.parametrize("service", SERVICES)
def test_an_unknown_config_key_is_a_clear_error(service: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", f"services.{service}", "--set", "no_such_key=1", "--print-config"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert "no_such_key" in r.stderr
