"""Versioned prompt templates."""

from __future__ import annotations

from pathlib import Path

import pytest

from shared.messages import SubTask
from shared.vlm.brains import Executor, Planner
from shared.vlm.prompts import PROMPTS_DIR, load_template, render


def test_latest_and_pinned_versions(tmp_path: Path) -> None:
    (tmp_path / "greet.v1.txt").write_text("hello $name")
    (tmp_path / "greet.v2.txt").write_text("hi $name")
    assert load_template("greet", tmp_path).id == "greet.v2"
    assert load_template("greet.v1", tmp_path).render(name="a") == "hello a"
    with pytest.raises(ValueError, match="missing values for name"):
        load_template("greet", tmp_path).render()
    with pytest.raises(ValueError, match="no prompt template"):
        load_template("nothing", tmp_path)
    with pytest.raises(ValueError, match="bad template name"):
        load_template("../etc/passwd", tmp_path)


def test_shipped_templates_render() -> None:
    names = sorted({p.name.split(".v")[0] for p in PROMPTS_DIR.glob("*.v*.txt")})
    assert {"executor_system", "executor_user", "planner_system", "planner_user", "sbm_system", "sbm_user",
            "repair_user"} <= set(names)  # fmt: skip
    assert "farthest" not in render("executor_system")  # no mission-specific hints in the system prompt
    for role in ("executor_system", "sbm_system"):
        assert '"decision"' in render(role) and '"sub_tasks"' not in render(role)
    assert '"sub_tasks"' in render("planner_system")


def test_executor_prompt_carries_plan_and_memory() -> None:
    ex = Executor(None, "dbm")  # type: ignore[arg-type]
    plan = [SubTask(instruction="find the pillars", done_when="seen"), SubTask(instruction="approach", done_when="")]
    text = ex.user_prompt("Go there.", plan[1], 1, plan, ["step 1: left low"], "depth 1.5 m")
    assert "Mission: Go there." in text
    assert "Current sub-task (2 of 2): approach" in text
    assert "ok 1. find the pillars (done when: seen)" in text and "-> 2. approach" in text
    assert "- step 1: left low" in text and "Your last decision: (none yet)" in text
    sbm = Executor(None, "sbm")  # type: ignore[arg-type]
    text = sbm.user_prompt("Go there.", None, 0, [], [], "")
    assert "sub-task" not in text and "Mission: Go there." in text
    assert Planner(None).prompt_id == "planner_system.v1+planner_user.v1"  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        Executor(None, "triple")  # type: ignore[arg-type]
