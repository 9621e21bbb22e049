"""The case study through MAVLink: `uvla mission ... --vehicle mavlink` (emulator + bridge + follow sim)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import REPO

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_case_study_succeeds_through_mavlink(tmp_path: Path) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "mission",
            "Go to the farthest pillar while avoiding the middle one.",
            "--vehicle",
            "mavlink",
            "--report",
            str(tmp_path),
            "--wall-limit",
            "300",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "outcome: SUCCESS" in out.stdout
    assert (tmp_path / "mission.mcap").is_file()
