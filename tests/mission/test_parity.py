"""Parity: the in-process composition (the benchmark's fast path) and the multi-process Zenoh
stack in lockstep give the same outcome and the same trajectory for the same scenario and seed.

Tolerance, stated: the trajectories agree within 1.0 m at every common step of the first 20 s of
sim time, and the outcome is the same. They agree to 1e-9 m for the first hundreds of steps;
then a braking end can fall one 20 ms step later across processes than in one process, and the
rest of the run is shifted by that step (measured: 0.05 to 0.6 m at worst over 20 s).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from services.mission.benchmark import EpisodeSpec
from services.mission.inprocess import options_for, run_composed
from services.mission.runner import overrides, run_mission
from services.recorder.mcap_log import read_recording
from shared.messages import NavState

pytestmark = pytest.mark.integration
TOLERANCE_M = 1.0
WINDOW_STEPS = 1000  # 20 s at 50 Hz


def test_inprocess_is_exactly_repeatable() -> None:
    spec = EpisodeSpec("case_study", 0.5, seed=-1)
    runs = []
    for _ in range(2):
        traj: list[NavState] = []
        opts = options_for(spec)
        row = run_composed(opts, overrides(opts), trajectory=traj)
        runs.append((row, [(n.seq, n.position_ned_m, n.euler_rad) for n in traj]))
    assert runs[0][0]["outcome"] == "success"
    assert runs[0] == runs[1]


def test_inprocess_and_zenoh_agree(tmp_path: Path) -> None:
    spec = EpisodeSpec("case_study", 0.5, seed=-1)
    opts = options_for(spec)
    traj: list[NavState] = []
    fast = run_composed(opts, overrides(opts), trajectory=traj)
    opts.report_dir = str(tmp_path / "zenoh")
    with open(tmp_path / "progress.txt", "w") as out:
        slow = run_mission(opts, out=out)
    assert slow.recording is not None
    zen: dict[int, tuple[float, ...]] = {}
    for r in read_recording(slow.recording):
        if r.topic.endswith("/nav/state"):
            zen.setdefault(int(r.data["seq"]), tuple(r.data["position_ned_m"]))
    ip = {n.seq: n.position_ned_m for n in traj}
    common = sorted(k for k in set(ip) & set(zen) if k <= WINDOW_STEPS)
    assert len(common) > 0.9 * WINDOW_STEPS
    first = next((k for k in common if max(abs(a - b) for a, b in zip(ip[k], zen[k], strict=True)) > 1e-9), None)
    assert first is None or first > 100, f"the runs part at step {first}: not a one-step shift but a different start"
    worst = max(max(abs(a - b) for a, b in zip(ip[k], zen[k], strict=True)) for k in common)
    print(f"parity: {len(common)} common steps, identical to step {first}, worst deviation {worst:.2e} m; "
          f"outcomes {fast['outcome']} / {slow.status}")  # fmt: skip
    assert worst <= TOLERANCE_M
    assert fast["outcome"] == slow.status == "success"
