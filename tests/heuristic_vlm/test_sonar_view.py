"""The embedded executor's reading of the sonar fan: contacts from rendered fans (the physics and the
fan the sonar service draws, through JPEG as the executor receives it), and how they steer it."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from services.heuristic_vlm.app import App
from services.heuristic_vlm.sonar_view import (
    SEARCHING,
    Contact,
    SonarParams,
    assist,
    blocked_ahead,
    find_contacts,
)
from shared.frames import decode_image, encode_image
from shared.messages import ModelDecision
from shared.ping360 import PingSettings, ScanPattern, SonarMount
from shared.scenario import load_scenario
from shared.sonar_fan import FanAccumulator, FanGeometry
from shared.sonar_physics import SonarScene
from shared.vlm.brains import Executor
from shared.vlm.client import VlmClient
from shared.vlm.config import VlmConfig

GEOMETRY = FanGeometry(range_m=10.0, half_sector_rad=math.pi / 2, width_px=320)


def fan(
    scenario: str, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, seed: int = 0, ntu: float = -1.0
) -> np.ndarray:
    """One sweep of the default scan, drawn and JPEG'd as the sonar service publishes it."""
    scene = SonarScene(load_scenario(scenario))
    settings, pattern, mount = PingSettings.for_range(10.0), ScanPattern(), SonarMount()
    acc = FanAccumulator(GEOMETRY)
    for n in range(pattern.sweep_pings() + 1):
        b = mount.bearing_rad(pattern.angle(n))
        data = scene.ping(
            (x, y, 1.5),
            (0.0, 0.0, yaw),
            b,
            settings,
            seed=seed,
            index=n,
            mount_frd_m=mount.position_frd_m,
            turbidity_ntu=ntu,
        )
        acc.add(yaw + b, math.radians(1.8), data, settings.range_m(), 0)
    return decode_image(encode_image(acc.render(yaw, 0), "jpeg", 80))


def near(
    contacts: list[Contact], range_m: float, bearing_deg: float, tol_m: float = 0.25, tol_deg: float = 5.0
) -> Contact:
    found = [
        c
        for c in contacts
        if abs(c.range_m - range_m) < tol_m and abs(math.degrees(c.bearing_rad) - bearing_deg) < tol_deg
    ]
    assert found, f"nothing at {range_m} m {bearing_deg} deg in {contacts}"
    return found[0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_case_study_pillars_are_objects_and_the_tank_is_walls(seed: int) -> None:
    contacts = find_contacts(fan("case_study", seed=seed), GEOMETRY)
    # From the head (0.15 m ahead of the centre): near pillar 1.54 m at -23 deg, middle 3.1 m ahead.
    assert near(contacts, 1.54, -23.0).kind == "object"
    assert near(contacts, 3.1, 0.0).kind == "object"
    walls = [c for c in contacts if c.kind == "wall"]
    assert walls and all(c.width_m > 1.2 for c in walls)
    assert any(abs(c.range_m - 8.85) < 0.3 for c in walls)  # the tank's far wall at x = 9 m
    # Nothing is made up between the vehicle and the near pillar.
    assert min(c.range_m for c in contacts) > 1.3


def test_a_buoy_in_open_water_is_the_only_contact() -> None:
    (buoy,) = find_contacts(fan("open_water_target"), GEOMETRY)
    assert buoy.kind == "object" and buoy.range_m == pytest.approx(4.31, abs=0.15)
    assert math.degrees(buoy.bearing_rad) == pytest.approx(15.4, abs=3.0)


def test_tunnel_barrier_is_two_walls_with_the_passage_between() -> None:
    contacts = find_contacts(fan("tunnel"), GEOMETRY)
    barrier = [c for c in contacts if c.kind == "wall" and c.range_m < 3.0]
    assert len(barrier) == 2 and {c.bearing_rad > 0 for c in barrier} == {True, False}
    assert not [c for c in contacts if c.kind == "object"]
    # The passage: straight ahead the first echo is the tank's far wall.
    ahead = [c for c in contacts if abs(c.bearing_rad) < math.radians(3)]
    assert ahead and min(c.range_m for c in ahead) > 8.0


def test_murky_water_does_not_change_what_the_sonar_shows() -> None:
    clear = find_contacts(fan("case_study", ntu=0.5), GEOMETRY)
    murky = find_contacts(fan("case_study", ntu=18.0), GEOMETRY)
    assert [(c.kind, round(c.range_m, 1)) for c in clear[:2]] == [
        (c.kind, round(c.range_m, 1)) for c in murky[:2]
    ]


def test_turning_turns_the_contacts() -> None:
    turned = find_contacts(fan("case_study", yaw=math.radians(-20.0)), GEOMETRY)
    # Heading 20 deg to port, the near pillar (-23 deg) is almost ahead and the middle one to starboard.
    near(turned, 1.54, -3.0)
    near(turned, 3.1, 20.0)


def reply(decision: str, velocity: str = "medium", why: str = "") -> ModelDecision:
    return ModelDecision(
        reasoning=why or "camera reasoning. Map: A(1.00,0.00,)", decision=decision, velocity=velocity
    )  # type: ignore[arg-type]


def test_a_forward_step_into_an_echo_becomes_a_turn_to_the_freer_side() -> None:
    wall_ahead = [
        Contact(range_m=0.5, bearing_rad=0.05, strength=250, width_m=2.0, kind="wall"),
        Contact(range_m=1.0, bearing_rad=math.radians(40), strength=250, width_m=2.0, kind="wall"),
    ]
    r = assist(reply("forward", "high"), wall_ahead)
    assert r.decision == "left" and r.velocity == "low" and r.reasoning.startswith("Sonar: a wall 0.5 m")
    assert r.reasoning.endswith("Map: A(1.00,0.00,)")  # the camera's map goes on to the next step
    assert blocked_ahead(wall_ahead, 0.23, SonarParams()) is not None
    # Far enough: the step goes as the camera chose it.
    clear = [Contact(range_m=2.0, bearing_rad=0.0, strength=250, width_m=2.0, kind="wall")]
    assert assist(reply("forward", "high"), clear) == reply("forward", "high")
    # Beside the path is not in the way.
    assert assist(
        reply("forward", "high"),
        [Contact(range_m=0.8, bearing_rad=math.radians(80), strength=250, width_m=0.3, kind="object")],
    ) == reply("forward", "high")


def test_a_search_turns_and_closes_in_on_a_compact_echo_out_of_camera_range() -> None:
    searching = reply(
        "right", "medium", f"I see no buoy. Nothing to go for in view; {SEARCHING}: right medium."
    )
    left_far = [Contact(range_m=5.0, bearing_rad=math.radians(-35), strength=200, width_m=0.3, kind="object")]
    r = assist(searching, left_far, seek=True)
    assert (r.decision, r.velocity) == ("left", "medium") and "an object 5.0 m 35 deg left" in r.reasoning
    ahead = [Contact(range_m=5.0, bearing_rad=math.radians(4), strength=200, width_m=0.3, kind="object")]
    assert (assist(searching, ahead, seek=True).decision, assist(searching, ahead, seek=True).velocity) == (
        "forward",
        "high",
    )
    # Walls are not targets; close echoes are the camera's; missions to other things do not seek.
    assert assist(searching, [dataclass_replace(ahead[0], kind="wall")], seek=True) == searching
    assert assist(searching, [dataclass_replace(ahead[0], range_m=0.8)], seek=True) == searching
    assert assist(searching, ahead, seek=False) == searching
    # A decision that is not a search is left alone.
    assert assist(reply("left", "low", "passing the pillar"), ahead, seek=True) == reply(
        "left", "low", "passing the pillar"
    )


def dataclass_replace(c: Contact, **kw: object) -> Contact:
    import dataclasses

    return dataclasses.replace(c, **kw)  # type: ignore[arg-type]


def test_the_embedded_model_reads_the_second_image_through_its_api() -> None:
    """Through the VLM client and the HTTP API: with only murk in the camera, the fan's buoy turns the search."""
    murk = encode_image(np.full((240, 320, 3), (70, 80, 60), np.uint8), "jpeg", 85)
    sonar = encode_image(fan("open_water_target", yaw=math.radians(60.0)), "jpeg", 80)
    mission = "Go to the orange buoy."
    import httpx

    with VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=App()), env={}) as client:
        camera_only, _ = Executor(client, "sbm").decide(mission, None, 0, [], [], "depth 1.50 m", murk)
        with_sonar, _ = Executor(client, "sbm").decide(
            mission,
            None,
            0,
            [],
            [],
            "depth 1.50 m",
            murk,
            sonar_jpeg=sonar,
            sonar_note=GEOMETRY.describe() + " (0.2 s old)",
        )
    assert SEARCHING in camera_only.reasoning and camera_only.decision == "right"  # it searches clockwise
    # The buoy is 45 deg to port of a vehicle heading 60 deg to starboard: the search turns to it.
    assert with_sonar.decision == "left"
    assert re.search(r"I turn towards an object 4\.[2-5] m 4[2-8] deg left", with_sonar.reasoning), (
        with_sonar.reasoning
    )
