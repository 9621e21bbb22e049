"""`uvla fleet`: three vehicle stacks (each its own simulator, MPC, camera, enhance, cerebellum, link
emulator, recorder: 21 processes) on one router with one model server and one brain gateway.

Each vehicle's outcome is that of its single-vehicle run of the same scenario and seed (the
in-process run, which tests/mission/test_parity.py holds equal to the multi-process one), each
vehicle's recording holds its own key spaces only, and every plan that came down to a vehicle
answers a request of that vehicle (its request ids, its mission text): nothing crossed over."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from services.mission.benchmark import classify
from services.mission.inprocess import run_composed
from services.mission.runner import MissionOptions, overrides
from services.recorder.mcap_log import read_recording
from shared.scenario import load_scenario
from tests.support import REPO

pytestmark = pytest.mark.integration
# The fleet itself: about 3 minutes on 2 loaded cores (21 service processes start): `make test-slow`.
slow = pytest.mark.slow

# Short missions: one on a board, one in open water, one past an obstacle (each as its single
# run ends it, success or failure).
FLEET = {"auv0": "letter_choice", "auv1": "open_water_target", "auv2": "obstacle_target"}


def single_run(scenario: str) -> dict[str, object]:
    sc = load_scenario(scenario)
    o = MissionOptions(text=sc.mission, scenario=scenario, seed=-1)
    return run_composed(o, overrides(o))


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str]:
    out = tmp_path_factory.mktemp("fleet")
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            "from services.cli import main; raise SystemExit(main())",
            "fleet",
            "--vehicles",
            "3",
            "--scenario",
            ",".join(FLEET.values()),
            "--report",
            str(out),
            "--no-report",
            "--wall-limit",
            "400",
            "--prometheus-targets",
            str(out / "targets.json"),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return out, proc.returncode, proc.stdout + proc.stderr


@slow
def test_each_vehicle_ends_as_its_single_vehicle_run(fleet_run: tuple[Path, int, str]) -> None:
    out, code, text = fleet_run
    results = {r["vehicle"]: r for r in json.loads((out / "fleet.json").read_text())}
    assert set(results) == set(FLEET), text[-3000:]
    for vehicle, scenario in FLEET.items():
        got, want = results[vehicle], single_run(scenario)
        assert got["scenario"] == scenario
        # The outcome and how it ended; the exact distances and step counts are printed, not
        # asserted: a lockstep hand-over race in the motion path (see the report) can shift a
        # motion by one 20 ms step on a loaded machine.
        assert (got["status"], classify(got["status"], got["reason"])) == (
            want["outcome"],
            classify(str(want["outcome"]), str(want["reason"])),
        ), (vehicle, got, want)
        print(
            f"{vehicle} {scenario}: fleet {got['status']} '{got['reason']}' {got['decisions']} decisions; "
            f"single {want['outcome']} '{want['reason']}' {want['steps']} decisions"
        )
        assert got["plans"] >= 1  # the shore gateway planned for it
    # The fleet's exit code is 0 only when every vehicle succeeded.
    assert code == (0 if all(r["status"] == "success" for r in results.values()) else 1), text[-2000:]
    assert "fleet: " in text


@slow
def test_every_message_stays_in_its_vehicles_key_space(fleet_run: tuple[Path, int, str]) -> None:
    out, _, text = fleet_run
    for vehicle in FLEET:
        records = read_recording(out / vehicle / "mission.mcap")
        assert records, f"{vehicle}: empty recording\n{text[-2000:]}"
        ours = [r for r in records if r.topic.startswith(("/uvla/", "uvla/")) or "/uvla/" in r.topic]
        others = {
            r.topic for r in ours if not any(f"{part}/{vehicle}/" in r.topic for part in ("uvla", "shore"))
        }
        assert not others, f"{vehicle}'s recording holds other vehicles' keys: {sorted(others)[:10]}"
        asked = {
            (r.data["request_id"], r.data["mission"])
            for r in records
            if r.topic.endswith("/uplink/plan_request") and f"/shore/{vehicle}/" in r.topic
        }
        plans = [r.data for r in records if r.topic.endswith(f"/uvla/{vehicle}/downlink/plan")]
        assert asked and plans, vehicle
        assert {(p["request_id"], p["mission"]) for p in plans} <= asked, (vehicle, plans, asked)
        assert all(p["mission"] == load_scenario(FLEET[vehicle]).mission for p in plans)


def test_a_fleet_option_that_does_not_fit_is_an_error_before_anything_starts(tmp_path: Path) -> None:
    from services.mission.fleet import main

    assert main(["--vehicles", "3", "--scenario", "case_study,tunnel", "--report", str(tmp_path)]) == 2
    assert main(["--vehicles", "0", "--report", str(tmp_path)]) == 2
    assert main(["--vehicles", "2", "--scenario", "no_such_scenario", "--report", str(tmp_path)]) == 2
    assert not list(tmp_path.iterdir())


@slow
def test_prometheus_targets_name_each_vehicle(fleet_run: tuple[Path, int, str]) -> None:
    out, _, _ = fleet_run
    targets = json.loads((out / "targets.json").read_text())
    by_vehicle: dict[str, set[str]] = {}
    for t in targets:
        by_vehicle.setdefault(t["labels"]["vehicle"], set()).add(t["labels"]["service"])
    assert by_vehicle["shore"] == {"heuristic_vlm", "brain_gateway"}
    for vehicle in FLEET:
        assert {"sim", "mpc", "cerebellum", "link_emu", "camera", "enhance"} <= by_vehicle[vehicle]
    ports = [t["targets"][0] for t in targets]
    assert len(ports) == len(set(ports))
