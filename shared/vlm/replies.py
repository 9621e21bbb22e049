"""A model's text reply -> a typed decision or plan, or a typed `BadReply`.

The JSON object is found in prose or code fences, repaired only where the repair is unambiguous
(trailing commas, single quotes, Python literals, the case and plain synonyms of enum values,
"true"/"false" strings), and validated with `jsonschema` against the same schemas that are sent
as `response_format`.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import re
from typing import Any, Literal

import jsonschema

from shared.messages import DONE_CONDITIONS, MAX_TEXT, TASK_ACTIONS, ModelDecision, SubTask, SubTaskSpec
from shared.mission_spec import COLOURS, KINDS, RANKS
from shared.motion import DIRECTIONS, VELOCITY_LEVELS
from shared.wire import DecodeError, from_plain, to_jsonable

BadKind = Literal["no_json", "invalid_json", "schema"]

DECISION_SCHEMA: dict[str, Any] = {
    "title": "decision",
    "type": "object",
    "properties": {
        "reasoning": {"type": "string"},
        "decision": {"type": "string", "enum": list(DIRECTIONS)},
        "velocity": {"type": "string", "enum": list(VELOCITY_LEVELS)},
        "sub_task_done": {"type": "boolean"},
        "mission_done": {"type": "boolean"},
        "answer": {"type": "string"},
    },
    "required": ["reasoning", "decision", "velocity", "sub_task_done", "mission_done"],
    "additionalProperties": False,
}

# The typed form of a sub-task (optional: a plan in prose only is valid, but then only a wide link
# can carry it): what the vehicle renders its instruction from when the plan crosses a narrow link.
_SIDES = ["", "left", "right"]
TARGET_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "kind": {"type": "string", "enum": list(KINDS)},
        "colour": {"type": "string", "enum": ["", *COLOURS]},
        "letter": {"type": "string", "maxLength": 1},
        "rank": {"type": "string", "enum": ["", *RANKS]},
        "ordinal": {"type": "integer", "minimum": 1, "maximum": 9},
        "side": {"type": "string", "enum": _SIDES},
    },
    "required": ["kind"],
    "additionalProperties": False,
}
TYPED_SUB_TASK_PROPERTIES: dict[str, Any] = {
    "action": {"type": "string", "enum": list(TASK_ACTIONS)},
    "target": TARGET_SCHEMA,
    "done": {"type": "string", "enum": list(DONE_CONDITIONS)},
    "distance_m": {"type": "number", "minimum": 0, "maximum": 50},
    "side": {"type": "string", "enum": _SIDES},
    "obstacle": {
        "type": ["object", "null"],
        "properties": {
            "target": TARGET_SCHEMA,
            "every": {"type": "boolean"},
            "clearance_m": {"type": "number", "minimum": 0, "maximum": 20},
        },
        "required": ["target"],
        "additionalProperties": False,
    },
}
_TYPED_KEYS = frozenset(TYPED_SUB_TASK_PROPERTIES)

PLAN_SCHEMA: dict[str, Any] = {
    "title": "plan",
    "type": "object",
    "properties": {
        "reasoning": {"type": "string"},
        "sub_tasks": {
            "type": "array",
            "maxItems": 64,
            "items": {
                "type": "object",
                "properties": {
                    "instruction": {"type": "string", "minLength": 1},
                    "done_when": {"type": "string"},
                    **TYPED_SUB_TASK_PROPERTIES,
                },
                "required": ["instruction", "done_when"],
                "additionalProperties": False,
            },
        },
        "refusal": {"type": "string"},
    },
    "required": ["reasoning", "sub_tasks"],
    "additionalProperties": False,
}

_DECISION_VALIDATOR = jsonschema.Draft202012Validator(DECISION_SCHEMA)
_PLAN_VALIDATOR = jsonschema.Draft202012Validator(PLAN_SCHEMA)

# Synonyms that name exactly one enum value (left/right are yaw rotations).
_DIRECTION_ALIASES = {
    "turn left": "left",
    "turn_left": "left",
    "rotate left": "left",
    "yaw left": "left",
    "turn right": "right",
    "turn_right": "right",
    "rotate right": "right",
    "yaw right": "right",
    "forwards": "forward",
    "ahead": "forward",
    "move forward": "forward",
    "go forward": "forward",
    "back": "backward",
    "backwards": "backward",
    "reverse": "backward",
    "move backward": "backward",
    "stop": "hold",
    "stay": "hold",
    "wait": "hold",
    "hover": "hold",
}
_VELOCITY_ALIASES = {"slow": "low", "fast": "high", "mid": "medium", "moderate": "medium", "normal": "medium"}
_BOOL_WORDS = {"true": True, "false": False, "yes": True, "no": False}
_INSTR_MAX = 1024


class BadReply(ValueError):
    """The reply holds no usable JSON (no_json, invalid_json) or breaks the schema (schema)."""

    def __init__(self, kind: BadKind, message: str) -> None:
        super().__init__(f"{kind}: {message}")
        self.kind: BadKind = kind
        self.message = message


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanReply:
    reasoning: str
    sub_tasks: tuple[SubTask, ...]
    refusal: str = ""  # non-empty: the planner declined (then sub_tasks is empty)
    specs: tuple[SubTaskSpec | None, ...] = ()  # the typed form of each sub-task, where the model gave one

    @property
    def typed(self) -> tuple[SubTaskSpec, ...] | None:
        """Every sub-task's typed form, or None if a sub-task has none (prose only: no compact plan)."""
        if not self.sub_tasks or len(self.specs) != len(self.sub_tasks) or any(s is None for s in self.specs):
            return None
        return tuple(s for s in self.specs if s is not None)


def spec_json(spec: SubTaskSpec) -> dict[str, Any]:
    """A typed sub-task as the plan reply's JSON carries it (distances in metres, defaults left out)."""
    out = to_jsonable(spec)
    out["target"] = {k: v for k, v in out["target"].items() if v not in ("", 1) or k == "kind"}
    cm = out.pop("distance_cm")
    if cm:
        out["distance_m"] = cm / 100
    if not out["side"]:
        del out["side"]
    if out["obstacle"] is None:
        del out["obstacle"]
    else:
        ob = out["obstacle"]
        ob["target"] = {k: v for k, v in ob["target"].items() if v not in ("", 1) or k == "kind"}
        out["obstacle"] = {k: v for k, v in ob.items() if k == "target" or v}
    return out


def _spec_from_json(i: int, s: dict[str, Any]) -> SubTaskSpec | None:
    typed = {k: v for k, v in s.items() if k in _TYPED_KEYS}
    if not typed:
        return None
    missing = [k for k in ("action", "target", "done") if k not in typed]
    if missing:
        raise BadReply("schema", f"sub_tasks/{i}: a typed sub-task needs {', '.join(missing)}")
    data = {k: v for k, v in typed.items() if k != "distance_m"}
    if "distance_m" in typed:
        data["distance_cm"] = round(typed["distance_m"] * 100)
    try:
        return from_plain(SubTaskSpec, data)
    except DecodeError as e:
        raise BadReply("schema", f"sub_tasks/{i}: {e}") from None


_FENCE = re.compile(r"```[ \t]*(?:json|JSON|json5)?[ \t]*\n?(.*?)```", re.S)


def _balanced_objects(text: str) -> list[str]:
    """Every top-level {...} span, braces inside quoted strings ignored."""
    out: list[str] = []
    depth = 0
    start = -1
    quote = ""
    esc = False
    for i, ch in enumerate(text):
        if quote:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == quote:
                quote = ""
            continue
        if ch in "\"'" and depth > 0:
            # An apostrophe inside prose between objects is not a string opener; only inside objects.
            quote = ch
        elif ch == "{":
            if depth == 0:
                start = i
            depth += 1
        elif ch == "}" and depth > 0:
            depth -= 1
            if depth == 0:
                out.append(text[start : i + 1])
    return out


def _candidates(text: str) -> list[str]:
    fenced = [m.group(1).strip() for m in _FENCE.finditer(text)]
    spans: list[str] = []
    for block in fenced:
        spans.extend(_balanced_objects(block))
    if not spans:
        spans = _balanced_objects(text)
    return spans


_WORD = re.compile(r"[A-Za-z_]+")


def _map_bare_words(s: str, mapping: dict[str, str]) -> str:
    """Replace bare words (outside quoted strings) by their mapping."""
    out: list[str] = []
    i = 0
    quote = ""
    while i < len(s):
        ch = s[i]
        if quote:
            out.append(ch)
            if ch == "\\" and i + 1 < len(s):
                out.append(s[i + 1])
                i += 2
                continue
            if ch == quote:
                quote = ""
            i += 1
            continue
        if ch in "\"'":
            quote = ch
            out.append(ch)
            i += 1
            continue
        m = _WORD.match(s, i)
        if m:
            w = m.group(0)
            out.append(mapping.get(w, w))
            i = m.end()
            continue
        out.append(ch)
        i += 1
    return "".join(out)


_TRAILING_COMMA = re.compile(r",(\s*[}\]])")


def _load(span: str) -> Any:
    """json.loads, then the unambiguous repairs; raises ValueError if none works."""
    try:
        return json.loads(span)
    except ValueError:
        pass
    fixed = _TRAILING_COMMA.sub(
        r"\1", _map_bare_words(span, {"True": "true", "False": "false", "None": "null"})
    )
    try:
        return json.loads(fixed)
    except ValueError:
        pass
    # Single quotes and the rest of Python's literal syntax.
    py = _map_bare_words(span, {"true": "True", "false": "False", "null": "None"})
    try:
        value = ast.literal_eval(py)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        raise ValueError("not valid JSON even after repair") from None
    json.dumps(value)  # a set or bytes literal is not JSON
    return value


def _extract(text: str) -> list[Any]:
    if not isinstance(text, str) or not text.strip():
        raise BadReply("no_json", "the reply is empty")
    spans = _candidates(text)
    if not spans:
        if "{" in text:
            raise BadReply(
                "invalid_json", "a JSON object starts but never closes (unbalanced braces or quotes)"
            )
        raise BadReply("no_json", "no JSON object in the reply")
    values: list[Any] = []
    errors: list[str] = []
    for span in spans:
        try:
            v = _load(span)
        except (ValueError, TypeError) as e:
            errors.append(str(e))
            continue
        if isinstance(v, dict):
            values.append(v)
    if not values:
        raise BadReply(
            "invalid_json", f"the JSON object does not parse ({errors[0] if errors else 'not an object'})"
        )
    return values


def _norm_keys(obj: dict[str, Any], known: set[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in obj.items():
        key = str(k).strip().lower().replace(" ", "_").replace("-", "_")
        if key in known and key not in out:
            out[key] = v
        elif key not in known:
            continue  # extra keys are dropped (models add "confidence" and the like)
    return out


def _norm_enum(v: Any, allowed: tuple[str, ...], aliases: dict[str, str]) -> Any:
    if not isinstance(v, str):
        return v
    s = v.strip().lower()
    if s in allowed:
        return s
    return aliases.get(s, v)


def _norm_bool(v: Any) -> Any:
    if isinstance(v, str) and v.strip().lower() in _BOOL_WORDS:
        return _BOOL_WORDS[v.strip().lower()]
    if isinstance(v, int) and not isinstance(v, bool) and v in (0, 1):
        return bool(v)
    return v


def _schema_error(validator: jsonschema.Draft202012Validator, obj: Any) -> str | None:
    errs = sorted(validator.iter_errors(obj), key=lambda e: list(e.absolute_path))
    if not errs:
        return None
    e = errs[0]
    where = "/".join(str(p) for p in e.absolute_path) or "(root)"
    return f"{where}: {e.message}"


def _pick(values: list[Any], normalise: Any, validator: jsonschema.Draft202012Validator) -> dict[str, Any]:
    valid: list[dict[str, Any]] = []
    first_error = ""
    for v in values:
        obj = normalise(v)
        err = _schema_error(validator, obj)
        if err is None:
            if obj not in valid:
                valid.append(obj)
        elif not first_error:
            first_error = err
    if len(valid) == 1:
        return valid[0]
    if len(valid) > 1:
        raise BadReply("schema", f"{len(valid)} different JSON objects in the reply; send exactly one")
    raise BadReply("schema", first_error)


def _normalise_decision(v: dict[str, Any]) -> dict[str, Any]:
    obj = _norm_keys(v, set(DECISION_SCHEMA["properties"]))
    if "decision" in obj:
        obj["decision"] = _norm_enum(obj["decision"], DIRECTIONS, _DIRECTION_ALIASES)
    if "velocity" in obj:
        obj["velocity"] = _norm_enum(obj["velocity"], VELOCITY_LEVELS, _VELOCITY_ALIASES)
    for k in ("sub_task_done", "mission_done"):
        if k in obj:
            obj[k] = _norm_bool(obj[k])
    if obj.get("answer") is None:
        obj.pop("answer", None)
    return obj


def parse_decision(text: str) -> ModelDecision:
    """The executor's reply as the one decision type (validated: the enums are Direction/VelocityLevel)."""
    obj = _pick(_extract(text), _normalise_decision, _DECISION_VALIDATOR)
    return ModelDecision(
        reasoning=obj["reasoning"].strip()[:MAX_TEXT],
        decision=obj["decision"],
        velocity=obj["velocity"],
        sub_task_done=obj["sub_task_done"],
        mission_done=obj["mission_done"],
        answer=str(obj.get("answer", "")).strip()[:256],
    )


def _normalise_plan(v: dict[str, Any]) -> dict[str, Any]:
    obj = _norm_keys(v, set(PLAN_SCHEMA["properties"]))
    subs = obj.get("sub_tasks")
    if isinstance(subs, list):
        fixed: list[Any] = []
        for s in subs:
            if isinstance(s, str):
                s = {"instruction": s, "done_when": ""}  # a bare instruction is unambiguous
            elif isinstance(s, dict):
                s = _norm_keys(s, {"instruction", "done_when", *_TYPED_KEYS})
                s.setdefault("done_when", "")
                _norm_typed(s)
            fixed.append(s)
        obj["sub_tasks"] = fixed
    if obj.get("refusal") is None:
        obj.pop("refusal", None)
    return obj


def _lower(v: Any) -> Any:
    return v.strip().lower() if isinstance(v, str) else v


def _norm_target(t: Any) -> Any:
    if not isinstance(t, dict):
        return t
    t = _norm_keys(t, set(TARGET_SCHEMA["properties"]))
    for k in ("kind", "colour", "rank", "side"):
        if k in t:
            t[k] = "" if t[k] is None else _lower(t[k])
    if isinstance(t.get("letter"), str):
        t["letter"] = t["letter"].strip().upper()
    return t


def _norm_typed(s: dict[str, Any]) -> None:
    """Case and empty values of the typed fields (models write "Approach", null for none)."""
    for k in ("action", "done", "side"):
        if k in s:
            s[k] = _lower(s[k])
    if s.get("side") is None:
        s.pop("side", None)
    if s.get("distance_m") is None:
        s.pop("distance_m", None)
    if "target" in s:
        s["target"] = _norm_target(s["target"])
    ob = s.get("obstacle")
    if isinstance(ob, dict):
        ob = _norm_keys(ob, {"target", "every", "clearance_m"})
        if "target" in ob:
            ob["target"] = _norm_target(ob["target"])
        if "every" in ob:
            ob["every"] = _norm_bool(ob["every"])
        s["obstacle"] = ob


def parse_plan(text: str) -> PlanReply:
    obj = _pick(_extract(text), _normalise_plan, _PLAN_VALIDATOR)
    refusal = str(obj.get("refusal", "")).strip()[:MAX_TEXT]
    subs = tuple(
        SubTask(
            instruction=s["instruction"].strip()[:_INSTR_MAX], done_when=s["done_when"].strip()[:_INSTR_MAX]
        )
        for s in obj["sub_tasks"]
    )
    if any(not s.instruction for s in subs):
        raise BadReply("schema", "sub_tasks: an instruction is blank")
    if not subs and not refusal:
        raise BadReply("schema", "sub_tasks: empty, and no refusal given")
    if subs and refusal:
        raise BadReply("schema", "a plan with sub_tasks must not also carry a refusal")
    specs = tuple(_spec_from_json(i, s) for i, s in enumerate(obj["sub_tasks"]))
    return PlanReply(
        reasoning=obj["reasoning"].strip()[:MAX_TEXT],
        sub_tasks=subs,
        refusal=refusal,
        specs=specs if any(x is not None for x in specs) else (),
    )
