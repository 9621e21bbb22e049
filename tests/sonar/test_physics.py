"""The simulated Ping360's physics: ranges, beam, spreading, absorption, shadow, floor, ring-down, speckle."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from shared.ping360 import PingSettings, ping_duration_s
from shared.scenario import Scenario, load_scenario, parse_scenario
from shared.sonar_physics import SonarPhysics, SonarScene, absorption_db_per_m

S10 = PingSettings.for_range(10.0)
POSE = ((0.0, 0.0, 1.5), (0.0, 0.0, 0.0))


def world(
    objects: list[dict[str, Any]], floor_m: float = 30.0, open_water: bool = True, ntu: float = 0.5
) -> Scenario:
    return parse_scenario(
        {
            "name": "test",
            "tank": {
                "x_min_m": -50.0,
                "x_max_m": 50.0,
                "y_min_m": -50.0,
                "y_max_m": 50.0,
                "floor_depth_m": floor_m,
                "open_water": open_water,
            },
            "water": {"turbidity_ntu": ntu},
            "start": {"position_m": [0.0, 0.0, 1.5]},
            "objects": objects,
        }
    )


def peak(levels: np.ndarray, s: PingSettings = S10, beyond_m: float = 0.6) -> tuple[float, float]:
    """(range, level) of the strongest sample beyond the ring-down."""
    i0 = int(beyond_m / s.bin_m())
    i = i0 + int(np.argmax(levels[i0:]))
    return (i + 0.5) * s.bin_m(), float(levels[i])


WALL_AHEAD = {"id": "w", "kind": "wall", "position_m": [4.0, -3.0], "end_m": [4.0, 3.0], "thickness_m": 0.1}


def test_a_wall_ahead_is_heard_at_its_range_and_only_in_the_beam() -> None:
    scene = SonarScene(world([WALL_AHEAD]))
    r, level = peak(scene.levels_db(*POSE, 0.0, S10))
    assert r == pytest.approx(4.0 - 0.05, abs=0.06)  # the near face of the 10 cm wall
    assert level > 40.0  # dB over the noise floor
    # Looking along it (90 deg off) the wall is not in the beam (only the faint surface band is).
    _, side = peak(scene.levels_db(*POSE, math.pi / 2, S10))
    assert side < level - 35.0


def test_pillar_echo_follows_the_horizontal_beam_pattern() -> None:
    scene = SonarScene(world([{"id": "p", "kind": "pillar", "position_m": [5.0, 0.0], "radius_m": 0.1}]))
    on = peak(scene.levels_db(*POSE, 0.0, S10))[1]
    # The pillar subtends +-1.1 deg at 5 m; a 2 deg beam turned 4 deg away hears only its edge lobes.
    off = peak(scene.levels_db(*POSE, math.radians(4.0), S10))[1]
    far_off = peak(scene.levels_db(*POSE, math.radians(10.0), S10))[1]
    assert on - off > 15.0 and far_off < on - 40.0


def test_two_way_spreading_and_absorption_of_a_point_target() -> None:
    """A buoy is a point target: 40 log r of spreading less the 20 log r time-varied gain, plus 2 alpha r."""

    def level_at(x: float) -> float:
        return peak(
            SonarScene(
                world([{"id": "b", "kind": "buoy", "position_m": [x, 0.0], "z_m": 1.5, "radius_m": 0.2}])
            ).levels_db(*POSE, 0.0, S10)
        )[1]

    alpha = absorption_db_per_m(S10.transmit_frequency_khz)
    drop = level_at(2.2) - level_at(4.2)  # echo ranges 2 m and 4 m (the near surface of the 0.2 m sphere)
    assert drop == pytest.approx(20.0 * math.log10(2.0) + 2.0 * alpha * 2.0, abs=0.3)


def test_absorption_at_the_set_frequency() -> None:
    # Ainslie & McColm: fresh water at 15 C is pure-water absorption, ~f^2; sea water adds MgSO4.
    assert absorption_db_per_m(750) == pytest.approx(0.158, abs=0.005)
    assert absorption_db_per_m(1000) / absorption_db_per_m(500) == pytest.approx(4.0, rel=0.01)
    assert absorption_db_per_m(750, salinity_ppt=35.0) > absorption_db_per_m(750) + 0.05
    far = {"id": "w", "kind": "wall", "position_m": [8.0, -3.0], "end_m": [8.0, 3.0]}
    scene = SonarScene(world([far]))
    low = peak(scene.levels_db(*POSE, 0.0, PingSettings.for_range(10.0, transmit_frequency_khz=500)))[1]
    high = peak(scene.levels_db(*POSE, 0.0, PingSettings.for_range(10.0, transmit_frequency_khz=1000)))[1]
    expected = 2.0 * 7.95 * (absorption_db_per_m(1000) - absorption_db_per_m(500))
    assert low - high == pytest.approx(expected, abs=0.4)


def test_the_middle_pillar_shadows_the_far_one() -> None:
    """Case study: straight ahead the middle pillar (3.5 m) hides the far one (5.5 m) from the sonar too."""
    sc = load_scenario("case_study")
    levels = SonarScene(sc).levels_db(*POSE, 0.0, S10)
    r, level = peak(levels)
    assert r == pytest.approx(3.25, abs=0.05) and level > 40.0
    behind = levels[int(5.0 / S10.bin_m()) : int(6.0 / S10.bin_m())]
    assert behind.max() < 0.0
    # Without the middle pillar the far one answers.
    d = _as_dict(sc)
    d["objects"] = [o for o in d["objects"] if o["id"] != "middle_pillar"]
    d["success"]["avoid"] = []
    scene = SonarScene(parse_scenario(d))
    r2, level2 = peak(scene.levels_db(*POSE, math.atan2(0.3, 5.5), S10))
    assert r2 == pytest.approx(5.26, abs=0.06) and level2 > 40.0


def _as_dict(sc: Scenario) -> dict[str, Any]:
    import dataclasses

    d = dataclasses.asdict(sc)
    d["objects"] = [{k: v for k, v in o.items() if v is not None} for o in d["objects"]]
    return d


def test_the_floor_answers_within_the_vertical_beam() -> None:
    """1.5 m above the floor the 25 deg beam reaches it from ~3.5 m on; 28.5 m above it, never within 10 m."""
    shallow = SonarScene(world([], floor_m=3.0)).levels_db(*POSE, 0.0, S10)
    deep = SonarScene(world([], floor_m=30.0)).levels_db(*POSE, 0.0, S10)
    band = shallow[int(4.0 / S10.bin_m()) : int(9.0 / S10.bin_m())]
    assert band.mean() > deep[int(4.0 / S10.bin_m()) : int(9.0 / S10.bin_m())].mean() + 6.0
    assert (
        shallow[int(0.6 / S10.bin_m()) : int(1.4 / S10.bin_m())].max() < 0.0
    )  # nothing closer than the floor
    # Grazing: weaker than a wall at the same range.
    wall = SonarScene(world([WALL_AHEAD], floor_m=3.0)).levels_db(*POSE, 0.0, S10)
    assert peak(wall)[1] > band.max() + 20.0


def test_tunnel_walls_and_the_passage() -> None:
    scene = SonarScene(load_scenario("tunnel"))
    # Straight ahead the beam goes through the 1.2 m passage and on to the tank wall at x = 9 m.
    r, _ = peak(scene.levels_db(*POSE, 0.0, S10))
    assert r == pytest.approx(9.0, abs=0.05)
    # 20 deg to starboard: the barrier at x = 2.5 m.
    r, level = peak(scene.levels_db(*POSE, math.radians(20.0), S10))
    assert r == pytest.approx((2.5 - 0.05) / math.cos(math.radians(20.0)), abs=0.08) and level > 35.0


def test_ring_down_near_the_transducer() -> None:
    levels = SonarScene(world([])).levels_db(*POSE, 0.0, S10)
    near = levels[: int(0.1 / S10.bin_m())]
    assert near.min() > 35.0
    assert levels[int(0.55 / S10.bin_m()) : int(1.0 / S10.bin_m())].max() < 0.0


def test_speckle_is_seeded_by_seed_and_ping_index() -> None:
    scene = SonarScene(load_scenario("case_study"))
    a = scene.ping(*POSE, 0.1, S10, seed=3, index=7)
    assert a.dtype == np.uint8 and a.shape == (S10.number_of_samples,)
    assert np.array_equal(a, scene.ping(*POSE, 0.1, S10, seed=3, index=7))
    assert not np.array_equal(a, scene.ping(*POSE, 0.1, S10, seed=3, index=8))
    assert not np.array_equal(a, scene.ping(*POSE, 0.1, S10, seed=4, index=7))
    # Fully developed speckle: the noise floor's samples scatter, its median stays put.
    noise = [scene.ping(*POSE, math.pi / 2 + 0.3, S10, seed=1, index=i)[200:300] for i in range(20)]
    assert np.std(np.concatenate(noise)) > 5.0


def test_turbidity_barely_changes_what_the_sonar_hears() -> None:
    clear = SonarScene(world([WALL_AHEAD], ntu=0.5)).levels_db(*POSE, 0.0, S10)
    murky = SonarScene(world([WALL_AHEAD], ntu=18.0)).levels_db(*POSE, 0.0, S10)
    assert peak(murky)[1] == pytest.approx(peak(clear)[1], abs=0.5)
    empty = slice(int(1.0 / S10.bin_m()), int(3.0 / S10.bin_m()))
    # Volume backscatter of the silt stays under the receiver noise (0 dB).
    assert np.max(murky[empty]) < 0.0


def test_gain_setting_shifts_the_levels() -> None:
    scene = SonarScene(world([WALL_AHEAD]))
    normal = peak(scene.levels_db(*POSE, 0.0, S10))[1]
    high = peak(scene.levels_db(*POSE, 0.0, PingSettings.for_range(10.0, gain=2)))[1]
    assert high - normal == pytest.approx(SonarPhysics().gain_step_db, abs=0.01)


def test_a_ping_takes_the_motor_step_and_the_echo_time() -> None:
    s = PingSettings.for_range(10.0)
    expected = 2 * 0.006 + s.applied_transmit_us() * 1e-6 + 2 * 10.0 / 1500.0
    assert ping_duration_s(s, 2) == pytest.approx(expected, rel=0.01)
    assert ping_duration_s(PingSettings.for_range(20.0), 2) > ping_duration_s(s, 2) + 0.012
