"""Writes layout.json, the Foxglove layout that opens a recording (or the live view) in one step.

`.venv/bin/python deploy/foxglove/build_layout.py [--vehicle auv0]` regenerates it. In Foxglove: Layouts ->
Import from file -> layout.json. The file is Foxglove's exported-layout format (`configById`
with a mosaic `layout`); each panel's config is built with the Foxglove SDK's typed layout
classes (`foxglove.layouts`), so its keys are the app's own. The topics come from
`shared.foxglove_view`, the module that writes them (tests/recorder checks they agree).

Panels: the 3D view (tank, objects, goal zone, vehicle pose and trail, the transform tree, the
camera frustum), the raw and enhanced camera, the Log (decisions with their reasoning, sub-task
changes, plans, outcome), and plots of the velocity references against the measured rates and of
the thrust wrench.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import foxglove.layouts as fl

from shared.foxglove_view import FoxgloveTopics
from shared.transforms import WORLD_FRAME, base_frame

OUT = Path(__file__).resolve().parent / "layout.json"


def cfg(model: Any) -> dict[str, Any]:
    return dict(json.loads(model.to_json()))


def series(value: str, label: str) -> fl.PlotSeries:
    return fl.PlotSeries(value=value, label=label, enabled=True, timestamp_method="receiveTime")


def layout(vehicle: str = "auv0") -> dict[str, Any]:
    t = FoxgloveTopics.of(vehicle)
    three_d = fl.ThreeDeeConfig(
        follow_tf=base_frame(vehicle),
        follow_mode="follow-position",
        fixed_frame=WORLD_FRAME,
        camera_state=fl.ThreeDeeCameraState(
            distance=14.0,
            perspective=True,
            phi=55.0,
            theta_offset=-90.0,
            target=[0.0, 0.0, 0.0],
            target_offset=[0.0, 0.0, 0.0],
            target_orientation=[0.0, 0.0, 0.0, 1.0],
            fovy=45.0,
            near=0.05,
            far=500.0,
        ),
        transforms=fl.BaseRendererTransforms(show_label=True, axis_size=0.3, enable_preloading=True),
        topics={
            t.scene: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            t.pose: fl.BaseRendererPoseTopicSettings(
                visible=True, type="arrow", arrow_scale=[0.6, 0.15, 0.15]
            ),
            t.trail: fl.BaseRendererPosesTopicSettings(visible=True, type="line", line_width=0.04),
            t.raw_calibration: fl.BaseRendererCameraTopicSettings(visible=True),
        },
    )
    image = lambda topic, calibration: fl.ImageConfig(  # noqa: E731
        image_mode=fl.ImageModeConfig(image_topic=topic, calibration_topic=calibration)
    )
    control = fl.PlotConfig(
        paths=[
            series(f"{t.control}.surge_ref_mps", "surge reference (m/s)"),
            series(f"{t.control}.surge_mps", "surge (m/s)"),
            series(f"{t.control}.yaw_rate_ref_radps", "yaw-rate reference (rad/s)"),
            series(f"{t.control}.yaw_rate_radps", "yaw rate (rad/s)"),
        ],
        show_legend=True,
        legend_display="floating",
    )
    thrust = fl.PlotConfig(
        paths=[
            series(f"{t.thrust}.force.x", "surge force (N)"),
            series(f"{t.thrust}.force.y", "sway force, left (N)"),
            series(f"{t.thrust}.torque.z", "yaw torque, CCW (N m)"),
        ],
        show_legend=True,
        legend_display="floating",
    )
    log = fl.LogConfig(topic_to_render=t.log, min_log_level=1, show_name=True, show_time=True)
    panels = {
        "3D!uvla": cfg(three_d),
        "Image!raw": cfg(image(t.raw_image, t.raw_calibration)) | {"title": "camera (raw)"},
        "Image!enhanced": cfg(image(t.enhanced_image, t.enhanced_calibration))
        | {"title": "camera (enhanced)"},
        "RosOut!log": cfg(log) | {"title": "decisions and reasoning"},
        "Plot!velocity": cfg(control) | {"title": "velocity reference vs measured"},
        "Plot!thrust": cfg(thrust) | {"title": "thrust wrench"},
    }
    mosaic = {
        "direction": "row",
        "splitPercentage": 55,
        "first": {"direction": "column", "splitPercentage": 62, "first": "3D!uvla", "second": "RosOut!log"},
        "second": {
            "direction": "column",
            "splitPercentage": 50,
            "first": {"direction": "row", "first": "Image!raw", "second": "Image!enhanced"},
            "second": {"direction": "column", "first": "Plot!velocity", "second": "Plot!thrust"},
        },
    }
    return {
        "configById": panels,
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1.0},
        "layout": mosaic,
    }


def render(vehicle: str = "auv0") -> str:
    return json.dumps(layout(vehicle), indent=2, sort_keys=True) + "\n"


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicle", default="auv0")
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args()
    Path(args.out).write_text(render(args.vehicle))
    print(args.out)
