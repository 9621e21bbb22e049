"""The collision guard: its judgement on simulated pings, and in closed loop (simulator, sonar, MPC,
cerebellum composed in one process) against a model that always says "forward high" at a wall."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from services.cerebellum.guard import NO_RETURN, NOT_SCANNED, CollisionGuard, GuardConfig, first_return_m
from services.mission.inprocess import run_composed
from services.mission.runner import MissionOptions, overrides
from services.sonar.scan import Scan, SimulatedSonar
from shared.config import ConfigError
from shared.messages import ModelDecision, NavState, SonarPing
from shared.ping360 import PingSettings, ScanPattern, SonarMount
from shared.scenario import load_scenario
from shared.sonar_physics import SonarScene
from shared.vlm.client import ChatResult

WALL_SCENARIO = """
name = "wall_ahead"
mission = "Go forward."
[tank]
x_min_m = -2.0
x_max_m = 12.0
y_min_m = -4.0
y_max_m = 4.0
floor_depth_m = 3.0
open_water = %(open)s
[start]
position_m = [0.0, 0.0, 1.5]
[[objects]]
id = "wall"
kind = "wall"
position_m = [%(x)s, -4.0]
end_m = [%(x)s, 4.0]
thickness_m = 0.1
[success]
kind = "reach"
time_limit_s = %(limit)s
"""


def write_wall(tmp: Path, x: float, limit_s: float = 30.0, open_water: bool = False) -> Path:
    p = tmp / f"wall_ahead{'_open' if open_water else ''}.toml"
    p.write_text(WALL_SCENARIO % {"x": x, "limit": limit_s, "open": "true" if open_water else "false"})
    return p


def nav(x: float = 0.0, yaw: float = 0.0, seq: int = 0, stamp_ns: int = 0) -> NavState:
    return NavState(
        stamp_ns=stamp_ns,
        seq=seq,
        position_ned_m=(x, 0.0, 1.5),
        euler_rad=(0.0, 0.0, yaw),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


def sweep(path: Path, x: float = 0.0, yaw: float = 0.0, pings: int = 101) -> list[SonarPing]:
    """One pass of the default 180-degree scan from (x, 0), heading `yaw`."""
    scan = Scan(PingSettings.for_range(10.0), ScanPattern(), SonarMount(), 1500.0)
    sim = SimulatedSonar(SonarScene(load_scenario(str(path))), scan, seed=0)
    out: list[SonarPing] = []
    k = 0
    while len(out) < pings:
        out += sim.on_state(nav(x, yaw, k, k * 20_000_000))
        k += 1
    return out[:pings]


def test_first_return_skips_the_ring_down_and_speckle(tmp_path: Path) -> None:
    pings = sweep(write_wall(tmp_path, 1.5))
    ahead = min(pings, key=lambda p: abs(p.bearing_rad))
    r = first_return_m(ahead, 110, 3, 0.6)
    assert r == pytest.approx(1.5 - 0.05 - 0.15, abs=0.05)  # wall face, seen from the head 0.15 m forward
    side = min(pings, key=lambda p: abs(p.bearing_rad - math.pi / 2))
    assert first_return_m(side, 110, 3, 0.6) == pytest.approx(4.0, abs=0.1)  # the tank wall at y = 4 m


def test_a_wall_close_ahead_refuses_the_fast_forward_command_only(tmp_path: Path) -> None:
    g = CollisionGuard(GuardConfig(enabled="on"))
    for p in sweep(write_wall(tmp_path, 1.0)):  # the wall's face 0.95 m ahead: 0.65 m from the hull
        g.add(p)
    here, now = nav(stamp_ns=2_000_000_000), 2_000_000_000
    assert g.check("forward", "low", here, now).allowed  # 0.13 m + 0.05 m of braking leaves 0.47 m
    high = g.check("forward", "high", here, now)  # 0.52 m + 0.05 m leaves 0.08 m
    assert not high.allowed and "sonar return 0.9" in high.reason and "clearance 0.2 m" in high.reason
    assert g.check("left", "high", here, now).allowed and g.check("hold", "low", here, now).allowed
    assert g.check("backward", "high", here, now).allowed
    # Moved up to the wall (the returns stay where they were heard): now even the slow step is refused...
    close = nav(x=0.4, stamp_ns=now)
    assert not g.check("forward", "low", close, now).allowed
    # ...but backing away is not.
    assert g.check("backward", "low", close, now).allowed
    assert g.interventions == 2


def test_the_fence_refuses_a_move_to_its_edge_and_allows_one_away(tmp_path: Path) -> None:
    """The geofence needs no sonar: with the sonar part off it still refuses a forward that would end
    within its clearance of the edge (and nearer than now), and allows turns and moves away."""
    g = CollisionGuard(GuardConfig(enabled="off", fence_ned_m=(-2.0, 2.0, -3.0, 3.0), fence_clearance_m=0.3))
    assert g.check("forward", "high", nav(x=0.0), 0).allowed  # 1.7 m of water beyond the hull
    edge = nav(x=1.0)  # hull surface 0.7 m from the north side
    assert g.check("forward", "low", edge, 0).allowed  # 0.18 m on: 0.52 m left
    high = g.check("forward", "high", edge, 0)  # 0.57 m on: 0.13 m left
    assert (
        not high.allowed and "fence 0.70 m from the hull" in high.reason and "clearance 0.3 m" in high.reason
    )
    assert g.check("backward", "high", edge, 0).allowed and g.check("right", "high", edge, 0).allowed
    # Facing the south side from close to it: forward (away) is allowed, backward (towards) is not.
    south = nav(x=-1.5)
    assert g.check("forward", "medium", south, 0).allowed
    assert not g.check("backward", "low", south, 0).allowed
    assert not g.check("forward", "low", None, 0).allowed
    assert not g.check("forward", "low", nav(x=float("nan")), 0).allowed
    assert g.interventions == 4
    assert CollisionGuard(GuardConfig(enabled="off")).check("forward", "high", nav(x=100.0), 0).allowed


@pytest.mark.parametrize(
    "fence", [(1.0, 2.0, 3.0), (2.0, 1.0, -1.0, 1.0), (0.0, 1.0, 0.0, float("inf")), (0.0, 1.0, 1.0, 1.0)]
)
def test_a_malformed_fence_is_a_config_error(fence: tuple[float, ...]) -> None:
    with pytest.raises(ConfigError, match="fence_ned_m"):
        GuardConfig(fence_ned_m=fence)


def test_a_silent_sonar_is_a_lost_one(tmp_path: Path) -> None:
    g = CollisionGuard(GuardConfig(enabled="auto", sonar_timeout_s=3.0))
    assert g.check("forward", "high", nav(), 0).allowed  # auto: nothing heard yet, nothing to judge
    for p in sweep(write_wall(tmp_path, 8.0), pings=10):
        g.add(p)
    assert g.check("forward", "high", nav(stamp_ns=10**9), 10**9).allowed
    lost = g.check("forward", "high", nav(stamp_ns=5 * 10**9), 5 * 10**9)
    assert not lost.allowed and "sonar lost" in lost.reason
    assert not CollisionGuard(GuardConfig(enabled="on")).check("forward", "low", nav(), 0).allowed
    off = CollisionGuard(GuardConfig(enabled="off"))
    for p in sweep(write_wall(tmp_path, 1.0), pings=10):
        off.add(p)
    assert off.check("forward", "high", nav(), 10**9).allowed and off.pings == 0


def test_the_summary_is_eight_bytes_of_nearest_returns(tmp_path: Path) -> None:
    g = CollisionGuard(GuardConfig())
    for p in sweep(write_wall(tmp_path, 3.0)):
        g.add(p)
    s = g.summary(nav(stamp_ns=2 * 10**9), 2 * 10**9)
    assert len(s) == 8
    assert s[0] == pytest.approx(30 - 1, abs=1)  # the wall 2.95 m ahead of the hull's centre
    assert s[2] == pytest.approx(40, abs=2) and s[6] == pytest.approx(40, abs=2)  # tank walls abeam
    assert s[4] == NOT_SCANNED  # astern: a forward sector never looks there
    # Turned half round, what was ahead is astern.
    assert g.summary(nav(yaw=math.pi, stamp_ns=2 * 10**9), 2 * 10**9)[4] == pytest.approx(29, abs=1)
    open_water = CollisionGuard(GuardConfig())
    for p in sweep(write_wall(tmp_path, 30.0, open_water=True)):  # no tank; the wall beyond the sonar's 10 m
        open_water.add(p)
    assert open_water.summary(nav(stamp_ns=10**9), 10**9)[0] == NO_RETURN


class ForwardHigh:
    """A model that always says "forward high", whatever it sees."""

    def __init__(self) -> None:
        self.calls = 0
        self.with_sonar = 0
        self.overrides: list[str] = []

    def decide(
        self,
        mission: str,
        sub_task: object,
        sub_task_index: int,
        plan: object,
        history: object,
        state_text: str,
        image_jpeg: bytes,
        sonar_jpeg: bytes = b"",
        sonar_note: str = "",
    ) -> tuple[ModelDecision, ChatResult]:
        self.calls += 1
        self.with_sonar += bool(sonar_jpeg) and sonar_note.startswith("sonar fan: 10.0 m range")
        return (
            ModelDecision(reasoning="full ahead", decision="forward", velocity="high"),
            ChatResult(
                content="",
                reasoning="",
                latency_s=0.001,
                prompt_tokens=0,
                completion_tokens=0,
                retries=0,
                model="forward-high",
            ),
        )

    def overridden(self, decision: str, velocity: str, note: str) -> None:
        self.overrides.append(note)


def test_a_model_that_always_says_forward_high_at_a_wall_never_hits_it(tmp_path: Path) -> None:
    """Simulator, simulated sonar, MPC and cerebellum in one process, lockstep: with the guard the
    vehicle stops short of the wall and every later command is held (counted); without it, it hits."""
    scenario = str(write_wall(tmp_path, 4.0, limit_s=30.0))
    opts = MissionOptions(text="Go forward.", scenario=scenario, mode="sbm", sonar=True)
    model = ForwardHigh()
    guarded = run_composed(opts, overrides(opts), max_wall_s=300.0, executor=lambda bus: model)
    assert guarded["collisions"] == 0, guarded
    assert guarded["reason"].startswith("time limit")
    assert guarded["guard_interventions"] >= 5 and guarded["guard_interventions"] == len(model.overrides)
    assert model.with_sonar == model.calls  # the fan went with every question
    assert guarded["sonar_pings"] > 30 * 30  # ~39 pings a second of sim time
    sets = overrides(opts)
    sets["cerebellum"].append('guard.enabled="off"')
    unguarded = run_composed(opts, sets, max_wall_s=300.0, executor=lambda bus: ForwardHigh())
    assert unguarded["collisions"] >= 1 and "collision with wall" in unguarded["reason"], unguarded
    assert unguarded["guard_interventions"] == 0


OPEN_TANK = """
name = "fenced"
mission = "Go forward."
[tank]
x_min_m = -2.0
x_max_m = 5.0
y_min_m = -3.0
y_max_m = 3.0
floor_depth_m = 3.0
[start]
position_m = [0.0, 0.0, 1.5]
[success]
kind = "reach"
time_limit_s = 25.0
"""


def test_the_tank_walls_are_a_fence_without_any_sonar(tmp_path: Path) -> None:
    """The mission runner gives the guard the scenario's tank as its fence: "forward high" for 25 s
    stops short of the wall with no sonar at all; with `fence` off it drives into the tank."""
    scenario = tmp_path / "fenced.toml"
    scenario.write_text(OPEN_TANK)
    opts = MissionOptions(text="Go forward.", scenario=str(scenario), mode="sbm")
    assert "guard.fence_ned_m=[-2, 5, -3, 3]" in overrides(opts)["cerebellum"]
    model = ForwardHigh()
    fenced = run_composed(opts, overrides(opts), max_wall_s=300.0, executor=lambda bus: model)
    assert fenced["collisions"] == 0 and fenced["reason"].startswith("time limit"), fenced
    assert fenced["guard_interventions"] >= 5 and fenced["guard_interventions"] == len(model.overrides)
    assert all("fence" in note for note in model.overrides) and fenced["sonar_pings"] == 0
    loose = MissionOptions(text="Go forward.", scenario=str(scenario), mode="sbm", fence=False)
    assert not any("fence" in s for s in overrides(loose)["cerebellum"])
    hit = run_composed(loose, overrides(loose), max_wall_s=300.0, executor=lambda bus: ForwardHigh())
    assert hit["collisions"] >= 1 and "collision with tank" in hit["reason"], hit
