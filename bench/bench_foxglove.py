"""Cost of the outward-looking adapters per message: the Foxglove view (recorder and live view),
the recorder's write of a nav/state with its Foxglove channels, and the ROS 2 bridge's conversion
and CDR serialization of a camera frame."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench.common import median, record
from services.recorder.mcap_log import McapLog
from services.ros2_bridge import topics as rt
from services.ros2_bridge.convert import Ros2Converter
from shared import keys
from shared.foxglove_view import FoxgloveViewConfig, build_view
from shared.messages import CameraFrame, NavState, ThrusterCmd

N = 2000


def nav(k: int) -> NavState:
    t = k * 0.02
    return NavState(
        stamp_ns=k * 20_000_000,
        seq=k,
        position_ned_m=(0.3 * t, 0.1 * t, 1.5),
        euler_rad=(0.0, 0.0, 0.1 * t),
        velocity_body_mps=(0.3, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.1),
        depth_m=1.5,
    )


def per_call_us(fn, n: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn(k)
        times.append((time.perf_counter_ns() - t0) / 1e3)
    return median(times)


def main() -> None:
    view = build_view(FoxgloveViewConfig(scenario="case_study"), "auv0")
    # A camera-like frame (smooth water, some noise) at the camera's JPEG quality: about 40 KB, as rendered ones.
    yy, xx = np.mgrid[0:480, 0:640]
    base = np.stack([40 + xx / 8, 90 + yy / 6, 120 + (xx + yy) / 12], axis=-1)
    noisy = base + np.random.default_rng(0).normal(0, 6, base.shape)
    ok, buf = cv2.imencode(".jpg", np.clip(noisy, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 85])
    frame = CameraFrame(stamp_ns=1, seq=1, width=640, height=480, data=buf.tobytes())
    thrust = ThrusterCmd(stamp_ns=1, forces_n=(5.0,) * 8)
    nav_us = per_call_us(lambda k: view.feed(keys.NAV_STATE, nav(k), k * 20_000_000), N)
    frame_us = per_call_us(lambda k: view.feed(keys.CAMERA_RAW, frame, k), 200)
    thrust_us = per_call_us(lambda k: view.feed(keys.THRUSTERS_CMD, thrust, k), N)
    with tempfile.TemporaryDirectory() as tmp:
        log = McapLog(Path(tmp) / "b.mcap")

        def write_nav(k: int) -> None:
            n = nav(N + k)
            log.write("/uvla/auv0/nav/state", n, n.stamp_ns)
            for s in view.feed(keys.NAV_STATE, n, n.stamp_ns):
                log.write_sample(s)

        write_us = per_call_us(write_nav, N)
        log.close()
    conv = Ros2Converter("auv0", view.allocation, view.mounts)
    ros_nav_us = per_call_us(lambda k: [m.serialize() for _t, m in conv.feed(keys.NAV_STATE, nav(k))], N)
    ros_img_us = per_call_us(lambda k: [m.serialize() for _t, m in conv.image(frame, rt.IMAGE_RAW)], 200)
    record(
        {
            "foxglove_view_nav_us": (nav_us, "us"),
            "foxglove_view_frame_640x480_us": (frame_us, "us"),
            "foxglove_view_thrust_us": (thrust_us, "us"),
            "recorder_write_nav_with_foxglove_us": (write_us, "us"),
            "ros2_convert_serialize_nav_us": (ros_nav_us, "us"),
            "ros2_convert_serialize_frame_640x480_us": (ros_img_us, "us"),
        }
    )
    print(f"  (frame JPEG {len(frame.data)} bytes)")


if __name__ == "__main__":
    main()
