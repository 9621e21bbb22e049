"""Fault injection on real missions (lockstep, real processes, real router).

Each fault ends as a success or as a failure with its reason, never a hang; in lockstep the
simulator never integrates a step without a fresh controller command (so nothing runs on a stale
command); no decision or status record is lost from the recording up to the fault. The quick
faults run in `make test`; all of them in `make test-faults` (and `uvla faults` prints the table).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.mission.faults import FAULTS, run_fault

pytestmark = pytest.mark.integration
QUICK = ("kill_mpc", "kill_cerebellum", "model_garbage")


def _check(name: str, tmp_path: Path) -> None:
    o = run_fault(name, seed=1, out_dir=tmp_path)
    assert o.status in ("success", "failure"), o
    assert o.reason, o
    if not name.startswith("realtime"):
        assert o.steps_without_controller == 0, o
    else:
        assert o.zero_thrust_ms is not None and o.zero_thrust_ms <= 250.0, o
    assert o.decisions_lost == 0 and o.statuses_lost == 0, o


@pytest.mark.parametrize("name", QUICK)
def test_quick_faults(name: str, tmp_path: Path) -> None:
    _check(name, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in FAULTS if n not in QUICK])
def test_every_fault(name: str, tmp_path: Path) -> None:
    _check(name, tmp_path)


def test_time_to_zero_thrust_is_the_first_zeroing_after_the_kill(tmp_path: Path) -> None:
    # A zeroing at the mission's start (the clock released before the first answer) is not the fault's.
    from services.mission.faults import _thrust_figures

    (tmp_path / "services.log").write_text(
        "         sim | WARNING thruster command stale; zeroing age_s=0.408 lag_steps=0 zeroings=1\n"
        "    launcher | mpc exited with code -9; restarting in 0.5 s\n"
        "         sim | WARNING thruster command stale; zeroing age_s=0.055 lag_steps=2 zeroings=2\n"
    )
    assert _thrust_figures("realtime_kill_mpc", [], tmp_path) == (55.0, None)
    (tmp_path / "services.log").write_text("    launcher | mpc exited with code -9; restarting in 0.5 s\n")
    assert _thrust_figures("realtime_kill_mpc", [], tmp_path) == (None, None)
