"""The mission corpora (tests/data/missions/) are well formed: valid missions, unique texts, enough of each kind."""

from __future__ import annotations

import collections
import json
import re
import string
from pathlib import Path
from typing import Any

import pytest

from shared.mission_spec import MissionSpec

MISSIONS = Path(__file__).parent / "missions"
CATEGORIES = frozenset({
    "go_to", "superlative", "superlative_direction", "colour", "letter", "read", "pass_through",
    "avoid", "avoid_every", "avoid_distance", "avoid_middle", "sequence", "question", "closing", "noise",
})
WHYS = frozenset({"unknown_object", "other_language", "impossible", "not_a_mission", "unsupported_action"})
MIN_LINES = {"dev.jsonl": 150, "test.jsonl": 300, "ood.jsonl": 150}
MIN_PER_CATEGORY = {"dev.jsonl": 10, "test.jsonl": 10}
MIN_PER_WHY = 10


def _load(name: str) -> list[dict[str, Any]]:
    rows = []
    for n, line in enumerate((MISSIONS / name).read_text(encoding="utf-8").splitlines(), 1):
        assert line.strip(), f"{name}:{n}: blank line"
        row = json.loads(line)
        assert isinstance(row, dict), f"{name}:{n}: not an object"
        rows.append(row)
    return rows


def _key(text: str) -> str:
    """Case, spacing and punctuation do not make two texts different (punctuation-only texts stay themselves)."""
    return " ".join(re.findall(r"\w+", text.lower())) or text.strip()


@pytest.mark.parametrize("name", ["dev.jsonl", "test.jsonl"])
def test_every_expected_mission_decodes(name: str) -> None:
    for n, row in enumerate(_load(name), 1):
        where = f"{name}:{n} {row.get('text')!r}"
        assert set(row) <= {"text", "expected", "kind", "note"}, where
        assert isinstance(row["text"], str) and row["text"].strip(), where
        assert row["kind"] in CATEGORIES, where
        assert isinstance(row.get("note", ""), str), where
        spec = MissionSpec.from_json(row["expected"])  # DecodeError names the bad field
        assert spec.steps, f"{where}: a mission needs at least one step"
        for t in [s.target for s in spec.steps] + [a.target for a in spec.avoid]:
            assert t.letter == "" or t.letter in string.ascii_uppercase, f"{where}: letter {t.letter!r}"


def test_out_of_domain_lines_are_well_formed() -> None:
    for n, row in enumerate(_load("ood.jsonl"), 1):
        where = f"ood.jsonl:{n} {row.get('text')!r}"
        assert set(row) <= {"text", "why", "note"}, where
        assert isinstance(row["text"], str), where
        assert row["why"] in WHYS, where
        assert isinstance(row.get("note", ""), str), where


def test_texts_are_unique_across_all_files() -> None:
    seen: dict[str, str] = {}
    dups = []
    for name in MIN_LINES:
        for n, row in enumerate(_load(name), 1):
            k = _key(row["text"])
            if k in seen:
                dups.append(f"{name}:{n} {row['text']!r} repeats {seen[k]}")
            seen.setdefault(k, f"{name}:{n}")
    assert not dups, "\n".join(dups)


@pytest.mark.parametrize("name", sorted(MIN_LINES))
def test_files_meet_their_minimum_size(name: str) -> None:
    assert len(_load(name)) >= MIN_LINES[name]


@pytest.mark.parametrize("name", sorted(MIN_PER_CATEGORY))
def test_every_category_is_well_represented(name: str) -> None:
    counts = collections.Counter(row["kind"] for row in _load(name))
    short = {c: counts[c] for c in sorted(CATEGORIES) if counts[c] < MIN_PER_CATEGORY[name]}
    assert not short, f"{name}: categories under {MIN_PER_CATEGORY[name]}: {short}"


def test_every_refusal_reason_is_represented() -> None:
    counts = collections.Counter(row["why"] for row in _load("ood.jsonl"))
    short = {w: counts[w] for w in sorted(WHYS) if counts[w] < MIN_PER_WHY}
    assert not short, f"ood.jsonl: reasons under {MIN_PER_WHY}: {short}"
