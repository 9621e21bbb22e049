"""Parity: the in-process composition (the benchmark's fast path) and the multi-process Zenoh
stack in lockstep give the same outcome and the same trajectory for the same scenario and seed.

Tolerance, stated: the outcome is the same and the trajectories agree within 1e-6 m at every
common step of the whole episode (measured: about 2e-15 m, float rounding). Every clock hold that
decides a step travels on a path that no other message can overtake (see the lockstep protocol in
services/sim), so the multi-process run is as reproducible as the in-process one.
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
TOLERANCE_M = 1e-6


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
    common = sorted(set(ip) & set(zen))
    assert len(common) > 0.9 * min(len(ip), len(zen))
    first = next(
        (k for k in common if max(abs(a - b) for a, b in zip(ip[k], zen[k], strict=True)) > 1e-9), None
    )
    worst = max(max(abs(a - b) for a, b in zip(ip[k], zen[k], strict=True)) for k in common)
    print(
        f"parity: {len(common)} common steps, identical to step {first}, worst deviation {worst:.2e} m; "
        f"outcomes {fast['outcome']} / {slow.status}"
    )
    assert worst <= TOLERANCE_M
    assert fast["outcome"] == slow.status == "success"
    assert fast["steps"] == slow.decisions
