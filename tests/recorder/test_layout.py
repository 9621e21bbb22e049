"""deploy/foxglove/layout.json: what its generator writes, and every topic and field it shows is
one the recorder writes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

from shared.foxglove_view import CONTROL_SCHEMA, WRENCH_SCHEMA, FoxgloveTopics
from tests.recorder.mcap_check import Published, check_mcap
from tests.support import REPO

LAYOUT = REPO / "deploy" / "foxglove" / "layout.json"


def generator() -> Any:
    spec = importlib.util.spec_from_file_location(
        "build_layout", REPO / "deploy" / "foxglove" / "build_layout.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def leaves(node: Any) -> list[str]:
    return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])


def test_committed_layout_is_what_the_generator_writes() -> None:
    assert LAYOUT.read_text() == generator().render("auv0")


def test_layout_shows_what_the_recording_has(recording: tuple[Path, Published]) -> None:
    doc = json.loads(LAYOUT.read_text())
    panels = doc["configById"]
    assert sorted(leaves(doc["layout"])) == sorted(panels)
    assert {k.split("!")[0] for k in panels} == {"3D", "Image", "RosOut", "Plot"}
    c = check_mcap(recording[0])
    t = FoxgloveTopics.of("auv0")
    shown = set(panels["3D!uvla"]["topics"]) | {panels["RosOut!log"]["topicToRender"]}
    for key in ("Image!raw", "Image!enhanced"):
        mode = panels[key]["imageMode"]
        shown |= {mode["imageTopic"], mode["calibrationTopic"]}
    assert shown <= set(c.counts), shown - set(c.counts)
    assert panels["3D!uvla"]["followTf"] == "auv0/base_link"
    fields = {t.control: set(CONTROL_SCHEMA["properties"]), t.thrust: set(WRENCH_SCHEMA["properties"])}
    for key in ("Plot!velocity", "Plot!thrust"):
        for path in panels[key]["paths"]:
            topic, field = path["value"].split(".", 1)
            assert topic in c.counts and field.split(".")[0] in fields[topic], path["value"]
