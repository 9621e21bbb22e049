"""The benchmark's evaluation code: generated layouts, the absent-target judge, visibility, oracles.

The layouts are checked by properties a generator could break (seeded, sound, the ranges it
states, a blocked straight line where the task says so), the oracles on the real composed stack
(in process: the same services as the benchmark), and the stack is checked never to import any of it.
"""

from __future__ import annotations

import ast
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from services.mission.benchmark import (
    EpisodeSpec,
    classify,
    load_rows,
    markdown,
    newcombe,
    run_matrix,
    wilson,
)
from services.mission.evaluation import generators as gen
from services.mission.evaluation import visibility
from services.mission.evaluation.oracles import PerceptionOracle
from services.mission.inprocess import run_composed
from services.mission.report import MissionData, plot_trajectory
from services.mission.runner import MissionOptions, overrides
from services.sim.world import EpisodeJudge
from shared.bus import MemoryBus
from shared.mission_spec import MissionSpec, Step, TargetRef
from shared.scenario import NOT_FOUND, Scenario, ScenarioError, Success, load_scenario, parse_scenario
from tests.support import REPO

SEEDS = range(8)


@pytest.mark.parametrize("family", list(gen.FAMILIES))
def test_layouts_are_seeded_sound_and_within_the_stated_ranges(family: str) -> None:
    for seed in SEEDS:
        lay = gen.generate(family, seed)
        assert lay == gen.generate(family, seed), "the same seed must give the same layout"
        sc = lay.scenario
        assert gen.check(sc, {o.id: "gate" for o in sc.objects if o.kind == "wall"}) == ""
        assert parse_scenario(tomllib.loads(gen.scenario_toml(sc))) == sc
        assert lay.mission and isinstance(lay.spec, MissionSpec) and lay.spec.steps
        s = sc.success
        # The typed mission picks out exactly the judge's goal (and the avoid list), nothing else.
        assert gen.matching(sc, lay.spec.steps[-1].target) == ([s.goal] if s.goal else [])
        assert sorted(i for a in lay.spec.avoid for i in gen.matching(sc, a.target)) == sorted(s.avoid)
        if s.goal:
            x, y = sc.object(s.goal).position_m
            assert 3.0 <= math.hypot(x, y) <= 9.0 and abs(math.atan2(y, x)) <= math.radians(60) + 1e-9
        else:
            assert s.kind == "absent"
            named = lay.spec.steps[0].target
            assert not any(
                o.kind == named.kind and o.color_rgb == gen.COLOUR_RGB[named.colour] for o in sc.objects
            )
    assert len({gen.generate(family, s).scenario.objects for s in SEEDS}) > len(SEEDS) // 2, "seeds must vary"


def test_the_straight_line_is_blocked_where_the_task_says_so() -> None:
    for seed in SEEDS:
        sc = gen.generate("avoid", seed).scenario
        assert gen.line_blocked_by(
            (0, 0), sc.object("target").position_m, sc.object("obstacle"), gen.HULL_RADIUS_M
        )
        cs = gen.generate("case_study", seed).scenario
        assert gen.line_blocked_by(
            (0, 0), cs.object("far_pillar").position_m, cs.object("middle_pillar"), 0.3
        )
        tn = gen.generate("tunnel", seed).scenario
        left, right = tn.object("barrier_left").position_m, tn.object("barrier_right").position_m
        plugged = Scenario(name="plugged", tank=tn.tank, objects=(*tn.objects, gen.wall("plug", left, right)))
        plan = gen.FloorPlan(plugged)
        behind = plan.goal_cells(tn.object("target"), tn.success.goal_radius_m)
        assert not (behind & plan.reachable_from(0.0, 0.0)).any(), f"tunnel seed {seed}: a way round the gate"
        angle = math.atan2(left[0] - right[0], right[1] - left[1])  # the gate's axis from north
        assert abs(angle) <= math.radians(30) + 1e-6
        assert 1.0 - 1e-6 <= math.dist(left, right) <= 1.6 + 1e-6


def test_a_bad_layout_is_reported_not_passed() -> None:
    overlapping = Scenario(
        name="bad",
        objects=(gen.pillar("a", (3.0, 0.0), "red"), gen.pillar("b", (3.3, 0.0), "blue")),
        success=Success(goal="a"),
    )
    assert "apart" in gen.check(overlapping)
    on_start = Scenario(name="bad", objects=(gen.pillar("a", (0.5, 0.0), "red"),), success=Success(goal="a"))
    assert "start" in gen.check(on_start)
    with pytest.raises(ValueError, match="unknown family"):
        gen.generate("no_such_family", 0)


def test_absent_target_judge_wants_a_correct_not_found() -> None:
    sc = gen.generate("absent", 3).scenario
    start = np.array(sc.start.position_m)
    for answer, status in ((NOT_FOUND, "success"), ("  Not Found ", "success"), ("red buoy", "failure")):
        judge = EpisodeJudge(sc)
        judge.declare(True, answer)
        assert judge.update(start, 0, [], 1.0).status == status, answer
    judge = EpisodeJudge(sc)
    assert (
        judge.update(start, 0, [], sc.success.time_limit_s).status == "failure"
    )  # saying nothing is a time-out
    present = gen.generate("object", 3).scenario
    judge = EpisodeJudge(present)
    judge.declare(True, NOT_FOUND)
    v = judge.update(start, 0, [], 1.0)
    assert v.status == "failure" and "it is there" in v.reason
    with pytest.raises(ScenarioError, match="absent target has no goal"):
        parse_scenario(
            {
                "name": "x",
                "objects": [{"id": "p", "kind": "pillar", "position_m": [3, 0]}],
                "success": {"kind": "absent", "goal": "p"},
            }
        )


def test_a_generated_layout_loads_by_path_and_the_report_draws_it(tmp_path: Path) -> None:
    lay = gen.generate("tunnel", 5)
    path = gen.write_scenario(lay.scenario, tmp_path / "tunnel_5.toml")
    assert load_scenario(str(path)) == lay.scenario
    plot_trajectory(MissionData(), load_scenario(str(path)), tmp_path / "map.png")
    assert (tmp_path / "map.png").stat().st_size > 10_000


def test_no_service_of_the_stack_imports_the_evaluation_code() -> None:
    # The benchmark and the command lines (`uvla visibility`, `uvla bench`) are not services of the stack.
    allowed = {
        REPO / "services/mission/benchmark.py",
        REPO / "services/cli.py",
        REPO / "services/mission/cli.py",
    }
    offenders = []
    for f in (REPO / "services").rglob("*.py"):
        if "evaluation" in f.relative_to(REPO / "services").parts or f in allowed:
            continue
        tree = ast.parse(f.read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str):
                names = [node.value] if node.value.startswith("services.") else []
            if any(n.startswith("services.mission.evaluation") for n in names):
                offenders.append(str(f.relative_to(REPO)))
    assert offenders == []


def test_visibility_table_falls_with_turbidity_and_matches_a_fresh_measurement() -> None:
    table = visibility.load_table()
    assert set(table) == set(visibility.KINDS)
    for kind, by in table.items():
        ranges = [by[f"{n:g}"] for n in visibility.NTUS]
        assert all(a > b for a, b in zip(ranges, ranges[1:], strict=False)), (kind, ranges)
        assert ranges[0] > 3.0 and ranges[-1] < 1.5
    fresh = visibility.visibility_range_m("pillar", 5.0)
    assert abs(fresh - table["pillar"]["5"]) <= 0.05
    c_near, _ = visibility.contrast("buoy", 0.5, 5.0)
    c_far, _ = visibility.contrast("buoy", 3.0, 5.0)
    assert c_near > visibility.WEBER_THRESHOLD > c_far
    assert visibility.range_for("pillar", 5.0) == table["pillar"]["5"]
    assert table["pillar"]["10"] < visibility.range_for("pillar", 7.0) < table["pillar"]["5"]


def test_uvla_visibility_rejects_bad_input() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "visibility", "--kinds", "submarine"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "unknown kind" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "services.cli", "visibility", "--ntu", "muddy"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "--ntu" in r.stderr


def _oracle(cls: type, sc: Scenario, spec: MissionSpec, ntu: float) -> PerceptionOracle:
    return cls(sc, spec, MemoryBus(), ntu)


def test_perception_oracle_sees_only_what_is_in_view_and_range_and_not_behind_a_wall() -> None:
    spec = MissionSpec(steps=(Step(action="go_to", target=TargetRef(kind="pillar", colour="red")),))
    sc = Scenario(
        name="view",
        objects=(
            gen.pillar("ahead_near", (1.5, 0.0), "red"),
            gen.pillar("ahead_far", (5.0, 0.0), "blue"),
            gen.pillar("behind", (-1.5, 0.0), "green"),
            gen.pillar("walled", (5.0, 3.0), "yellow"),
            gen.wall("screen", (2.5, 0.8), (2.5, 5.0)),
        ),
        success=Success(goal="ahead_near"),
    )
    murky = _oracle(PerceptionOracle, sc, spec, 10.0)
    murky._look((0.0, 0.0, 0.0))
    assert set(murky.known) == set()  # 10 NTU: a pillar 1.3 m ahead is beyond its 0.86 m
    murky._look((0.7, 0.0, 0.0))
    assert "ahead_near" in murky.known and "ahead_far" not in murky.known
    clear = _oracle(PerceptionOracle, sc, spec, 0.5)
    clear._look((0.0, 0.0, 0.0))
    assert {"ahead_near", "ahead_far"} <= set(clear.known)
    assert "behind" not in clear.known and "walled" not in clear.known
    assert any(k.startswith("screen#") for k in clear.known)


@pytest.mark.integration
def test_oracles_drive_the_composed_stack_and_the_csv_resumes(tmp_path: Path) -> None:
    specs = [
        EpisodeSpec("tunnel", 0.5, "oracle_map", seed=1, layout="generated"),
        EpisodeSpec("absent", 0.5, "oracle_map", seed=1, layout="generated"),
    ]
    csv_path = tmp_path / "episodes.csv"
    assert run_matrix(specs, csv_path, workers=1, progress=False) == 2
    assert run_matrix(specs, csv_path, workers=1, progress=False) == 0  # resumable: nothing left to run
    rows = {r["key"]: r for r in load_rows(csv_path)}
    for s in specs:
        r = rows[s.key]
        assert r["outcome"] == "success", r
        assert Path(r["scenario"]).is_file() and float(r["cpu_s"]) > 0
    assert "reported the target as not found" in rows[specs[1].key]["reason"]
    table = markdown(list(rows.values()), "test")
    assert "| tunnel | oracle_map | 100 % [21, 100] (n=1)" in table


@pytest.mark.integration
def test_perception_oracle_searches_then_says_not_found(tmp_path: Path) -> None:
    # A small clear tank with a red pillar behind the start and a blue buoy; the mission wants a green pillar.
    sc = Scenario(
        name="absent_small",
        mission="Go to the green pillar.",
        tank=gen.fit_tank(()),
        objects=(gen.pillar("red", (-1.0, 1.8), "red"), gen.buoy("blue", (4.0, -1.0), "blue")),
        success=Success(kind="absent", time_limit_s=90.0),
    )
    spec = MissionSpec(steps=(Step(action="go_to", target=TargetRef(kind="pillar", colour="green")),))
    path = gen.write_scenario(sc, tmp_path / "absent_small.toml")
    opts = MissionOptions(text=sc.mission, scenario=str(path), mode="sbm", turbidity_ntu=0.5, seed=0)
    oracle: list[PerceptionOracle] = []
    row = run_composed(
        opts,
        overrides(opts),
        executor=lambda bus: oracle.append(PerceptionOracle(sc, spec, bus, 0.5)) or oracle[0],
    )
    assert row["outcome"] == "success" and "not found" in row["reason"], row
    assert {"red", "blue"} <= set(oracle[0].known)  # it looked round before saying so
    assert row["steps"] >= 4


def test_statistics() -> None:
    lo, hi = wilson(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.49, 0.943)
    d, lo, hi = newcombe(8, 10, 5, 10)  # Newcombe 1998, method 10 worked example shape
    assert round(d, 2) == 0.3 and lo < 0 < d < hi < 0.7
    assert classify("failure", "collision with wall (1 > 0)") == "collision"
    assert classify("failure", "time limit 150.0 s reached") == "timeout"
    assert classify("failure", "reported the target as not found, but it is there") == "declared"
    assert classify("success", "") == "success"
