"""The live view as a real process: a real WebSocket client on loopback speaks the Foxglove
WebSocket protocol to it, subscribes, and decodes a pose and an image."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import struct
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.asyncio.client import connect

from shared import keys, transforms
from shared.bus import ZenohBus
from shared.foxglove_view import FoxgloveTopics
from shared.messages import CameraFrame, SimClock
from tests.recorder.mcap_check import STEP_NS, jpeg, nav
from tests.support import Router, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration
T = FoxgloveTopics.of("auv0")
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


def publish_until(stop: threading.Event, router: Router, prefix: str, image: bytes) -> None:
    with ZenohBus.open(bus_config(router, prefix)) as bus:
        k = 0
        while not stop.is_set():
            bus.publish(keys.SIM_CLOCK, SimClock(stamp_ns=k * STEP_NS, step=k, mode="lockstep"))
            bus.publish(keys.NAV_STATE, nav(k))
            if k % 5 == 0:
                bus.publish(
                    keys.CAMERA_RAW,
                    CameraFrame(
                        stamp_ns=k * STEP_NS, seq=k // 5, state_seq=k, width=32, height=24, data=image
                    ),
                )
            k += 1
            stop.wait(0.02)


async def watch(
    url: str, wanted: set[str], timeout_s: float
) -> tuple[str | None, dict[str, Any], dict[str, list[tuple[int, bytes]]]]:
    """Connect, subscribe to `wanted` as they are advertised, collect a few messages of each."""
    got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in wanted}
    channels: dict[str, Any] = {}
    subs: dict[int, str] = {}
    async with connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:  # type: ignore[arg-type]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and any(len(v) < 3 for v in got.values()):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    new = [c for c in msg["channels"] if c["topic"] in wanted and c["topic"] not in channels]
                    for c in new:
                        channels[c["topic"]] = c
                        subs[len(subs) + 1] = c["topic"]
                    if new:
                        await ws.send(
                            json.dumps(
                                {
                                    "op": "subscribe",
                                    "subscriptions": [
                                        {"id": sid, "channelId": channels[t]["id"]}
                                        for sid, t in subs.items()
                                        if t in {c["topic"] for c in new}
                                    ],
                                }
                            )
                        )
                continue
            # Binary message data: opcode 1, subscription id (u32), log time (u64), payload.
            if frame[0] == 1:
                sid, log_ns = struct.unpack_from("<IQ", frame, 1)
                got[subs[sid]].append((log_ns, bytes(frame[13:])))
        return ws.subprotocol, channels, got


def decoder(channel: dict[str, Any]) -> Any:
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    schema = Schema(
        id=1, name=channel["schemaName"], encoding="protobuf", data=base64.b64decode(channel["schema"])
    )
    decode = DecoderFactory().decoder_for("protobuf", schema)
    assert decode is not None
    return decode


def test_a_websocket_client_decodes_a_pose_and_an_image(router: Router, prefix: str, tmp_path: Path) -> None:
    live = start_service("services.foxglove_live", router, prefix, tmp_path, args=["--set", "port=0"])
    stop = threading.Event()
    image = jpeg(77)
    pub = threading.Thread(target=publish_until, args=(stop, router, prefix, image), daemon=True)
    pub.start()
    try:
        deadline = time.monotonic() + 20
        while (
            not (m := re.search(r'"url": "(ws://127\.0\.0\.1:\d+)"', live.log()))
            and time.monotonic() < deadline
        ):
            time.sleep(0.1)
        assert m, live.log()[-2000:]
        wanted = {T.pose, T.raw_image, T.tf}
        subprotocol, channels, got = asyncio.run(watch(m.group(1), wanted, timeout_s=30))
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            bus.publish_raw(bus.key(keys.NAV_STATE), b"\x00garbage")
            deadline = time.monotonic() + 10
            while (
                metric_value(live.metrics(), "uvla_messages_rejected_total") < 1
                and time.monotonic() < deadline
            ):
                time.sleep(0.1)
        assert metric_value(live.metrics(), "uvla_messages_rejected_total") >= 1
    finally:
        stop.set()
        pub.join(10)
    assert live.stop() == 0
    assert subprotocol in SUBPROTOCOLS
    assert channels[T.pose]["schemaName"] == "foxglove.PoseInFrame"
    assert channels[T.raw_image]["schemaName"] == "foxglove.CompressedImage"
    assert all(len(v) >= 3 for v in got.values()), {k: len(v) for k, v in got.items()}
    pose_of = decoder(channels[T.pose])
    for log_ns, payload in got[T.pose]:
        p = pose_of(payload)
        k = log_ns // STEP_NS  # log time is sim time: it names the state the pose came from
        assert (p.timestamp.seconds * 10**9 + p.timestamp.nanos) == log_ns == k * STEP_NS
        position, q = transforms.body_pose(nav(k).position_ned_m, nav(k).euler_rad)
        assert p.frame_id == "world"
        assert (p.pose.position.x, p.pose.position.y, p.pose.position.z) == pytest.approx(position)
        assert (p.pose.orientation.x, p.pose.orientation.w) == pytest.approx((q[0], q[3]))
    image_of = decoder(channels[T.raw_image])
    for _log_ns, payload in got[T.raw_image]:
        img = image_of(payload)
        assert img.data == image and img.format == "jpeg" and img.frame_id == "auv0/camera"
