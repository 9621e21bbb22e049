"""Model reply -> typed decision/plan: extraction, unambiguous repair, schema validation."""

from __future__ import annotations

import json

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shared.messages import SubTask
from shared.mission_spec import Avoid, TargetRef
from shared.vlm.replies import DECISION_SCHEMA, PLAN_SCHEMA, BadReply, parse_decision, parse_plan, spec_json

GOOD = {
    "reasoning": "pillar ahead",
    "decision": "forward",
    "velocity": "low",
    "sub_task_done": False,
    "mission_done": False,
}


def test_plain_json() -> None:
    d = parse_decision(json.dumps(GOOD))
    assert (d.decision, d.velocity, d.sub_task_done, d.mission_done, d.answer) == (
        "forward",
        "low",
        False,
        False,
        "",
    )
    assert d.reasoning == "pillar ahead"


@pytest.mark.parametrize(
    "text",
    [
        "Sure, here is my decision:\n```json\n" + json.dumps(GOOD) + "\n```\nGood luck!",
        "```\n" + json.dumps(GOOD) + "\n```",
        "I looked carefully. " + json.dumps(GOOD) + " That is all.",
        json.dumps(GOOD)[:-1] + ",}",  # trailing comma
        "{'reasoning': 'pillar ahead', 'decision': 'forward', 'velocity': 'low', 'sub_task_done': False,"
        " 'mission_done': False}",
        json.dumps({**GOOD, "decision": "Forward", "velocity": "LOW"}),
        json.dumps({**GOOD, "decision": "move forward", "velocity": "slow"}),
        json.dumps({**GOOD, "sub_task_done": "false", "mission_done": 0}),
        json.dumps({**GOOD, "confidence": 0.9}),  # extra keys are dropped
        json.dumps(
            {
                "Reasoning": "pillar ahead",
                "Decision": "forward",
                "Velocity": "low",
                "Sub_Task_Done": False,
                "mission done": False,
            }
        ),
    ],
)
def test_repairs_unambiguous(text: str) -> None:
    d = parse_decision(text)
    assert (
        d.decision == "forward"
        and d.velocity == "low"
        and d.sub_task_done is False
        and d.mission_done is False
    )


def test_rotation_synonyms() -> None:
    assert parse_decision(json.dumps({**GOOD, "decision": "turn left"})).decision == "left"
    assert parse_decision(json.dumps({**GOOD, "decision": "Rotate Right"})).decision == "right"
    assert parse_decision(json.dumps({**GOOD, "decision": "stop"})).decision == "hold"


@pytest.mark.parametrize(
    ("text", "kind", "fragment"),
    [
        ("", "no_json", "empty"),
        ("I would go forward slowly.", "no_json", "no JSON"),
        ('{"reasoning": "x", "decision": "forw', "invalid_json", "never closes"),
        ('{"reasoning": "x" "decision": "forward"}', "invalid_json", "does not parse"),
        (json.dumps({**GOOD, "decision": "sideways"}), "schema", "decision"),
        (json.dumps({**GOOD, "velocity": "warp"}), "schema", "velocity"),
        (json.dumps({k: v for k, v in GOOD.items() if k != "mission_done"}), "schema", "mission_done"),
        (json.dumps({**GOOD, "sub_task_done": "maybe"}), "schema", "sub_task_done"),
        ("[1, 2, 3]", "no_json", "no JSON"),
        (json.dumps(GOOD) + " or maybe " + json.dumps({**GOOD, "decision": "left"}), "schema", "different"),
    ],
)
def test_bad_replies_are_typed(text: str, kind: str, fragment: str) -> None:
    with pytest.raises(BadReply) as e:
        parse_decision(text)
    assert e.value.kind == kind
    assert fragment in e.value.message


def test_same_object_twice_is_not_ambiguous() -> None:
    assert parse_decision(json.dumps(GOOD) + "\nagain: " + json.dumps(GOOD)).decision == "forward"


def test_answer_field_kept() -> None:
    assert parse_decision(json.dumps({**GOOD, "answer": " B "})).answer == "B"


def test_long_reasoning_truncated_to_message_limit() -> None:
    d = parse_decision(json.dumps({**GOOD, "reasoning": "x" * 10000}))
    assert len(d.reasoning) == 4096


def test_plan_parsing() -> None:
    text = (
        "Plan:\n```json\n"
        + json.dumps(
            {
                "reasoning": "think",
                "sub_tasks": [{"instruction": "find it", "done_when": "seen"}, "approach it"],
            }
        )
        + "\n```"
    )
    p = parse_plan(text)
    assert p.sub_tasks == (
        SubTask(instruction="find it", done_when="seen"),
        SubTask(instruction="approach it", done_when=""),
    )
    assert p.refusal == "" and p.reasoning == "think"


def test_plan_refusal_and_invalid_plans() -> None:
    p = parse_plan(json.dumps({"reasoning": "unclear", "sub_tasks": [], "refusal": "I cannot parse it"}))
    assert p.sub_tasks == () and p.refusal == "I cannot parse it"
    with pytest.raises(BadReply) as e:
        parse_plan(json.dumps({"reasoning": "r", "sub_tasks": []}))
    assert e.value.kind == "schema"
    with pytest.raises(BadReply) as e:
        parse_plan(json.dumps({"reasoning": "r", "sub_tasks": [{"instruction": ""}]}))
    assert e.value.kind == "schema"
    with pytest.raises(BadReply) as e:
        parse_plan(json.dumps({"reasoning": "r", "sub_tasks": 7}))
    assert e.value.kind == "schema"


def test_schemas_are_valid_json_schema() -> None:
    jsonschema.Draft202012Validator.check_schema(DECISION_SCHEMA)
    jsonschema.Draft202012Validator.check_schema(PLAN_SCHEMA)
    jsonschema.validate(GOOD, DECISION_SCHEMA)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=300))
def test_random_text_never_crashes(text: str) -> None:
    for parse in (parse_decision, parse_plan):
        try:
            parse(text)
        except BadReply as e:
            assert e.kind in ("no_json", "invalid_json", "schema")


@settings(max_examples=100, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(list(GOOD) + ["x", "answer"]),
        st.one_of(st.text(max_size=8), st.booleans(), st.integers(), st.none()),
        max_size=7,
    )
)
def test_random_objects_never_crash(obj: dict[str, object]) -> None:
    try:
        d = parse_decision(json.dumps(obj))
    except BadReply as e:
        assert e.kind == "schema"
    else:
        assert d.decision in ("forward", "backward", "left", "right", "hold")


# --- the typed form of sub-tasks (what a narrow link carries) ---------------------------------


def _typed_plan(*subs: dict[str, object]) -> str:
    return json.dumps({"reasoning": "r", "sub_tasks": list(subs)})


def test_typed_sub_tasks_are_read_with_their_case_and_units_normalised() -> None:
    reply = parse_plan(
        _typed_plan(
            {
                "instruction": "Pass the middle pillar",
                "done_when": "clear",
                "action": "Detour",
                "done": "CLEAR_PATH",
                "target": {"kind": "Pillar", "rank": "farthest"},
                "side": "Right",
                "distance_m": 0.6,
                "obstacle": {
                    "target": {"kind": "pillar", "rank": "middle", "colour": None},
                    "every": "false",
                },
            },
            {
                "instruction": "Approach the board with the letter r",
                "action": "approach",
                "done": "close",
                "target": {"kind": "board", "letter": "r"},
                "distance_m": 0.8,
            },
        )
    )
    typed = reply.typed
    assert typed is not None and len(typed) == 2
    detour, approach = typed
    assert (detour.action, detour.done, detour.side, detour.distance_cm) == (
        "detour",
        "clear_path",
        "right",
        60,
    )
    assert detour.target == TargetRef(kind="pillar", rank="farthest")
    assert detour.obstacle == Avoid(target=TargetRef(kind="pillar", rank="middle"))
    assert approach.target.letter == "R" and approach.distance_cm == 80
    assert [s.instruction for s in reply.sub_tasks] == [
        "Pass the middle pillar",
        "Approach the board with the letter r",
    ]
    # And back: the JSON the embedded planner writes parses to the same typed sub-task.
    again = parse_plan(_typed_plan({"instruction": "x", **spec_json(detour)}))
    assert again.typed == (detour,)


def test_prose_only_plans_still_parse_but_have_no_typed_form() -> None:
    prose = parse_plan(
        json.dumps({"reasoning": "r", "sub_tasks": [{"instruction": "go", "done_when": "there"}]})
    )
    assert prose.sub_tasks and prose.specs == () and prose.typed is None
    half = parse_plan(
        _typed_plan(
            {"instruction": "a", "action": "find", "done": "in_view", "target": {"kind": "buoy"}},
            {"instruction": "b"},
        )
    )
    assert (
        half.specs[0] is not None and half.specs[1] is None and half.typed is None
    )  # not all typed: no compact form


@pytest.mark.parametrize(
    ("sub", "fragment"),
    [
        ({"action": "swim", "done": "in_view", "target": {"kind": "buoy"}}, "sub_tasks/0/action"),
        ({"action": "find", "target": {"kind": "buoy"}}, "needs done"),
        ({"action": "find", "done": "in_view", "target": {"kind": "shark"}}, "sub_tasks/0/target/kind"),
        ({"action": "find", "done": "in_view", "target": {"kind": "buoy", "letter": "AB"}}, "letter"),
        ({"action": "approach", "done": "close", "target": {"kind": "buoy"}, "distance_m": -1}, "distance_m"),
    ],
)
def test_a_broken_typed_form_is_a_schema_error_fed_back_to_the_model(
    sub: dict[str, object], fragment: str
) -> None:
    with pytest.raises(BadReply) as e:
        parse_plan(_typed_plan({"instruction": "x", **sub}))
    assert e.value.kind == "schema" and fragment in e.value.message
