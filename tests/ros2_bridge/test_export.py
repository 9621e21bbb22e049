"""`uvla export --ros2-bag`: a recording becomes a ROS 2 bag that rosbags reads back, with the same
message counts as the recording and the simulator's values."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from services.recorder.service import Recorder, RecorderConfig
from shared import transforms
from shared.bus import MemoryBus
from shared.clock import WallClock
from tests.recorder.mcap_check import Published, check_mcap, synthetic_mission
from tests.support import REPO


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Published]:
    out = tmp_path_factory.mktemp("bag")
    bus = MemoryBus()
    rec = Recorder(RecorderConfig(out_dir=str(out), name="m"), bus, WallClock())
    published = synthetic_mission(bus, 120, on_step=lambda _k: rec.step())
    rec.close()
    return out / "m.mcap", published


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_reads_back_with_the_recordings_counts(
    recording: tuple[Path, Published], tmp_path: Path, storage: str
) -> None:
    path, pub = recording
    bag = tmp_path / "bag"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "services.cli",
            "export",
            str(path),
            "--ros2-bag",
            str(bag),
            "--storage",
            storage,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    rec = check_mcap(path).counts
    store = get_typestore(Stores.ROS2_HUMBLE)
    counts: Counter[str] = Counter()
    odom = []
    with Reader(bag) as reader:
        assert {c.topic: c.msgtype for c in reader.connections}["/auv0/odom"] == "nav_msgs/msg/Odometry"
        for conn, timestamp, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.topic == "/auv0/odom":
                odom.append((timestamp, msg))
            if conn.topic == "/auv0/camera/image_raw/compressed":
                assert bytes(msg.data) in {f.data for f in pub.raw} and msg.header.frame_id == "auv0/camera"
    assert counts["/auv0/odom"] == counts["/tf"] == rec["/uvla/auv0/nav/state"] == len(pub.nav)
    assert counts["/auv0/camera/image_raw/compressed"] == rec["/uvla/auv0/camera/raw/image"] == len(pub.raw)
    assert counts["/auv0/camera/image_enhanced/compressed"] == rec["/uvla/auv0/camera/enhanced/image"]
    assert counts["/auv0/thrust"] == rec["/uvla/auv0/thrusters/cmd"] == len(pub.thrust)
    assert counts["/auv0/decision"] == rec["/uvla/auv0/decision"] == len(pub.decisions)
    assert counts["/clock"] == rec["/uvla/auv0/sim/clock"] and counts["/tf_static"] == 1
    for (timestamp, o), n in zip(odom, pub.nav, strict=True):
        assert timestamp == n.stamp_ns == o.header.stamp.sec * 10**9 + o.header.stamp.nanosec  # sim time
        position, _ = transforms.body_pose(n.position_ned_m, n.euler_rad)
        assert (o.pose.pose.position.x, o.pose.pose.position.y, o.pose.pose.position.z) == pytest.approx(
            position
        )


def test_export_refuses_a_missing_recording_or_an_existing_bag(
    recording: tuple[Path, Published], tmp_path: Path
) -> None:
    from services.mission.export import main

    assert main([str(tmp_path / "none.mcap"), "--ros2-bag", str(tmp_path / "b")]) == 2
    (tmp_path / "exists").mkdir()
    assert main([str(recording[0]), "--ros2-bag", str(tmp_path / "exists")]) == 2
