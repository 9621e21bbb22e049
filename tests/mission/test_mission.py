"""`uvla mission` end to end on the embedded default: outcome, exit code, recording and report."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from services.mission.report import write_report
from services.mission.runner import MissionOptions, run_mission
from services.recorder.mcap_log import read_recording
from tests.support import REPO

pytestmark = pytest.mark.integration


def test_a_mission_that_cannot_succeed_ends_as_a_failure_with_its_reason(tmp_path: Path) -> None:
    opts = MissionOptions(
        text="Go to the farthest pillar while avoiding the middle one.",
        scenario=str(REPO / "tests/data/target_absent.toml"),
        report_dir=str(tmp_path),
        wall_limit_s=240.0,
    )
    with open(tmp_path / "progress.txt", "w") as out:
        r = run_mission(opts, out=out)
    assert r.code == 1 and r.status == "failure"
    assert any(why in r.reason for why in ("time limit", "collision", "declared done")), r.reason
    assert r.sim_s <= 31.0
    assert r.report is not None and (tmp_path / "trajectory.png").stat().st_size > 10_000


def test_cli_mission_exit_codes_and_replay(tmp_path: Path) -> None:
    bad = subprocess.run(
        [sys.executable, "-m", "services.cli", "mission", "go", "--scenario", "no_such_world"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and "unknown scenario" in bad.stderr
    empty = subprocess.run(
        [sys.executable, "-m", "services.cli", "mission", "  "],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert empty.returncode == 2 and "empty" in empty.stderr
    huge = subprocess.run(
        [sys.executable, "-m", "services.cli", "mission", "x" * 100_000],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert huge.returncode == 2 and "8192" in huge.stderr


def test_demo_succeeds_and_the_report_is_rebuilt_from_the_recording(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "demo", "--report", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "outcome: SUCCESS" in r.stdout
    records = read_recording(out / "mission.mcap")
    topics = {x.topic for x in records}
    assert {
        "/uvla/auv0/decision",
        "/uvla/auv0/nav/state",
        "/uvla/auv0/camera/raw/image",
        "/uvla/auv0/camera/enhanced/image",
        "/uvla/auv0/downlink/plan",
    } <= topics
    decisions = [x for x in records if x.topic.endswith("/decision")]
    assert len(decisions) == len((out / "mission.decisions.jsonl").read_text().splitlines()) > 5
    html = (out / "report.html").read_text()
    assert "success" in html and "chain-of-thought" in html
    replay = write_report(out / "mission.mcap", tmp_path / "replay")
    assert "success" in replay.read_text()
    assert (tmp_path / "replay" / "frames.png").stat().st_size > 20_000


SENTINEL = "sk-SENTINEL-d41d8cd98f00b204"


def test_single_brain_baseline_runs_the_case_study_through_zenoh(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The API key every model client sends must never be written anywhere (logs, recording, report).
    monkeypatch.setenv("UVLA_VLM_API_KEY", SENTINEL)
    # The rule-based executor without a plan may or may not reach the goal; what must hold is that
    # the baseline runs the same scenario to a verdict, one model call a step, with no cloud brain.
    opts = MissionOptions(
        text="Go to the farthest pillar while avoiding the middle one.",
        mode="sbm",
        report_dir=str(tmp_path),
        wall_limit_s=240.0,
        extra={"cerebellum": ["rules.max_steps=30"]},
    )
    with open(tmp_path / "progress.txt", "w") as out:
        r = run_mission(opts, out=out)
    assert r.status in ("success", "failure") and r.reason and r.decisions <= 30
    records = read_recording(tmp_path / "mission.mcap")
    decisions = [x.data for x in records if x.topic.endswith("/decision")]
    assert decisions and all(d["mode"] == "sbm" and d["reasoning"] for d in decisions)
    assert not any(x.topic.endswith("/downlink/plan") for x in records)  # no cloud brain in SBM
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(written) >= 5
    for p in written:
        assert SENTINEL.encode() not in p.read_bytes(), f"the API key leaked into {p}"
    # The recording is compressed: search what it holds, decoded.
    assert all(SENTINEL not in str(x.data) for x in records)


def test_a_mission_with_the_sonar_through_zenoh(tmp_path: Path) -> None:
    """`uvla mission --sonar on`: the sonar service in the stack, the simulator waiting for its pings, the
    executor shown its fan; the recording carries the fan and the {v}/sonar frame, the report shows it."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "mission",
            "Go to the farthest pillar while avoiding the middle one.",
            "--sonar",
            "on",
            "--report",
            str(tmp_path),
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "sonar on" in r.stdout and "outcome: SUCCESS" in r.stdout
    records = read_recording(tmp_path / "mission.mcap")
    topics = {x.topic for x in records}
    assert {"/uvla/auv0/sonar/ping", "/uvla/auv0/sonar/image", "/uvla/auv0/sonar/image/image"} <= topics
    # The sonar summary goes up on its own over a wide link, inside the compact telemetry over a narrow one.
    compact = [x.data for x in records if x.topic == "/uvla/auv0/uplink/telemetry_compact"]
    assert "/uvla/auv0/uplink/sonar_summary" in topics or any(t.get("sonar_nearest_dm") for t in compact), (
        topics
    )
    decisions = [x.data for x in records if x.topic == "/uvla/auv0/decision"]
    shown = [d["sonar_image_seq"] for d in decisions]
    # Every step had the fan as its second image, but the first: at t = 0 the head has pinged once and
    # drawn nothing yet (a fan comes every `image.every_pings` pings).
    assert len(shown) > 1 and all(s >= 0 for s in shown[1:]), shown
    frames = {t["child_frame_id"] for x in records if x.topic == "/tf" for t in x.data["transforms"]}
    assert "auv0/sonar" in frames
    assert "the sonar fan the executor was shown" in (tmp_path / "report.html").read_text()
    # Which form went up depends on when the first pings met a telemetry period while the link was
    # still wide (the 'or' above); where summaries went up on their own, the recording keeps bytes' length.
    summary = [x.data for x in records if x.topic == "/uvla/auv0/uplink/sonar_summary"]
    assert all(s["nearest_dm"] == {"bytes": 8} for s in summary), summary
