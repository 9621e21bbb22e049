"""Fixtures of the recorder's tests: one recorded synthetic mission, shared by the modules that read it."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.recorder.service import Recorder, RecorderConfig
from shared.bus import MemoryBus
from shared.clock import WallClock
from tests.recorder.mcap_check import Published, synthetic_mission


@pytest.fixture(scope="session")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Published]:
    """150 sim steps (3 s) of a mission, recorded by the real Recorder on an in-memory bus."""
    out = tmp_path_factory.mktemp("fox")
    bus = MemoryBus()
    rec = Recorder(RecorderConfig(out_dir=str(out), name="m"), bus, WallClock())
    published = synthetic_mission(bus, 150, on_step=lambda _k: rec.step())
    rec.close()
    return out / "m.mcap", published
