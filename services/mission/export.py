"""`uvla export <recording.mcap> --ros2-bag DIR`: a recording as a ROS 2 bag (rosbag2, via rosbags).

The bag holds the ROS 2 bridge's topics with the bridge's own conversion and CDR types
(`services/ros2_bridge`), so a bag and a live bridge agree message for message: nav/state ->
/{v}/odom and /tf, camera/raw|enhanced images -> /{v}/camera/image_*/compressed, thrusters/cmd
-> /{v}/thrust, decision -> /{v}/decision, sim/clock -> /clock, the sensor mounts -> /tf_static
once. A bag message's timestamp is the recording's log time (sim time in a simulation). Exit
codes: 0 written, 2 a bad argument (no such recording, the bag exists already).
"""

from __future__ import annotations

import argparse
import base64
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from services.recorder.mcap_log import Record, read_metadata, read_recording, segments
from services.ros2_bridge import topics as rt
from services.ros2_bridge.convert import Ros2Converter
from shared import keys, transforms
from shared.foxglove_view import FoxgloveTopics, own_topic
from shared.runtime import EXIT_CONFIG, EXIT_OK
from shared.vehicle import load_vehicle
from shared.wire import DecodeError, from_plain

SOURCES = (keys.NAV_STATE, keys.THRUSTERS_CMD, keys.DECISION, keys.SIM_CLOCK)
_NEVER = QosTime(0, 0)


def bag_qos(t: rt.RosTopic) -> Qos:
    """The topic's QoS as rosbag2 stores it (what `ros2 bag play` offers again)."""
    q = t.qos
    return Qos(
        QosHistory.KEEP_LAST,
        q.depth,
        QosReliability.RELIABLE if q.reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if q.transient_local else QosDurability.VOLATILE,
        _NEVER,
        _NEVER,
        QosLiveliness.AUTOMATIC,
        _NEVER,
        False,
    )


def export_bag(
    recording: Path,
    out: Path,
    storage: str = "mcap",
    vehicle_file: str = "bluerov2_heavy",
    mounts: transforms.SensorMounts | None = None,
) -> Counter[str]:
    """Write the bag; returns its message count per ROS 2 topic."""
    meta = read_metadata(recording)
    v = meta.get("vehicle", "auv0")
    conv = Ros2Converter(
        v,
        load_vehicle(vehicle_file).allocation_matrix().tolist(),
        (mounts or transforms.SensorMounts()).mounts(v),
    )
    by_name: dict[str, keys.Topic[Any]] = {own_topic(t, v): t for t in SOURCES}
    fox = FoxgloveTopics.of(v)
    images = {fox.raw_image: rt.IMAGE_RAW, fox.enhanced_image: rt.IMAGE_ENHANCED}
    store = get_typestore(Stores.ROS2_HUMBLE)
    counts: Counter[str] = Counter()
    records = read_recording(recording)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(out, version=9, storage_plugin=plugin) as bag:
        conns = {
            t.template: bag.add_connection(
                t.name(v), t.ros_type, typestore=store, offered_qos_profiles=[bag_qos(t)]
            )
            for t in rt.PUBLISHED
        }

        def put(t: rt.RosTopic, msg: object, log_ns: int) -> None:
            bag.write(conns[t.template], log_ns, msg.serialize())  # type: ignore[attr-defined]
            counts[t.name(v)] += 1

        put(
            rt.TF_STATIC,
            conv.static_tf(records[0].log_ns if records else 0),
            records[0].log_ns if records else 0,
        )
        for r in records:
            for t, m in _convert(conv, by_name, images, r):
                put(t, m, r.log_ns)
    return counts


def _convert(
    conv: Ros2Converter, by_name: dict[str, keys.Topic[Any]], images: dict[str, rt.RosTopic], r: Record
) -> list[tuple[rt.RosTopic, object]]:
    image_topic = images.get(r.topic)
    if image_topic is not None:
        # The image channel (foxglove.CompressedImage) holds the bytes; its publish time is the frame's stamp.
        return [
            conv.compressed(image_topic, r.stamp_ns, str(r.data["format"]), base64.b64decode(r.data["data"]))
        ]
    topic = by_name.get(r.topic)
    if topic is None:
        return []
    try:
        msg = from_plain(topic.msg, r.data)
    except DecodeError:
        return []  # a record this version cannot read back is left out, as the recorder rejected garbage
    return list(conv.feed(topic, msg))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla export", description="Convert a recording to a ROS 2 bag")
    p.add_argument("recording", help="an .mcap file written by the recorder (its segments are read too)")
    p.add_argument(
        "--ros2-bag", required=True, metavar="DIR", help="the bag directory to create (must not exist)"
    )
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="rosbag2 storage plugin")
    p.add_argument(
        "--vehicle-file", default="bluerov2_heavy", help="vehicle file (thruster allocation for the wrench)"
    )
    args = p.parse_args(argv)
    path = Path(args.recording)
    if not segments(path):
        print(f"uvla export: no such recording: {path}", file=sys.stderr)
        return EXIT_CONFIG
    out = Path(args.ros2_bag)
    if out.exists():
        print(f"uvla export: {out} exists already; not overwriting", file=sys.stderr)
        return EXIT_CONFIG
    counts = export_bag(path, out, args.storage, args.vehicle_file)
    for topic, n in sorted(counts.items()):
        print(f"{n:8d}  {topic}")
    print(f"ROS 2 bag ({args.storage}): {out}")
    return EXIT_OK
