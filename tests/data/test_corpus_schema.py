"""The mission corpora (tests/data/missions/) are well formed: valid missions, unique texts, enough of each kind."""

from __future__ import annotations

import collections
import json
import re
import string
from pathlib import Path
from typing import Any

import pytest

from shared.mission_spec import COLOURS, KINDS, MissionSpec

MISSIONS = Path(__file__).parent / "missions"
CATEGORIES = frozenset(
    {
        "go_to",
        "superlative",
        "superlative_direction",
        "colour",
        "letter",
        "read",
        "pass_through",
        "avoid",
        "avoid_every",
        "avoid_distance",
        "avoid_middle",
        "sequence",
        "question",
        "closing",
        "noise",
    }
)
WHYS = frozenset({"unknown_object", "other_language", "impossible", "not_a_mission", "unsupported_action"})
# dev2 / ood_dev: a second development corpus, written later by another developer (see the README).
MISSION_FILES = ("dev.jsonl", "test.jsonl", "dev2.jsonl")
OOD_FILES = ("ood.jsonl", "ood_dev.jsonl")
MIN_LINES = {"dev.jsonl": 150, "test.jsonl": 300, "ood.jsonl": 150, "dev2.jsonl": 300, "ood_dev.jsonl": 120}
MIN_PER_CATEGORY = {"dev.jsonl": 10, "test.jsonl": 10, "dev2.jsonl": 15}
MIN_PER_WHY = 10
MIN_LANGUAGES = {"ood_dev.jsonl": 10}  # other_language lines name their language in the note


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


@pytest.mark.parametrize("name", MISSION_FILES)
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


@pytest.mark.parametrize("name", OOD_FILES)
def test_out_of_domain_lines_are_well_formed(name: str) -> None:
    for n, row in enumerate(_load(name), 1):
        where = f"{name}:{n} {row.get('text')!r}"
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


@pytest.mark.parametrize("name", OOD_FILES)
def test_every_refusal_reason_is_represented(name: str) -> None:
    counts = collections.Counter(row["why"] for row in _load(name))
    short = {w: counts[w] for w in sorted(WHYS) if counts[w] < MIN_PER_WHY}
    assert not short, f"{name}: reasons under {MIN_PER_WHY}: {short}"


@pytest.mark.parametrize("name", sorted(MIN_LANGUAGES))
def test_other_languages_are_many(name: str) -> None:
    rows = [row for row in _load(name) if row["why"] == "other_language"]
    assert all(row.get("note") for row in rows), f"{name}: an other_language line without its language"
    languages = {row["note"] for row in rows}
    assert len(languages) >= MIN_LANGUAGES[name], f"{name}: {len(languages)} languages: {sorted(languages)}"


@pytest.mark.parametrize("name", MISSION_FILES)
def test_every_colour_appears_on_every_kind(name: str) -> None:
    seen = set()
    for row in _load(name):
        spec = MissionSpec.from_json(row["expected"])
        seen |= {(t.colour, t.kind) for t in [s.target for s in spec.steps] + [a.target for a in spec.avoid]}
    missing = sorted({(c, k) for c in COLOURS for k in KINDS} - seen)
    assert not missing, f"{name}: colour x kind never named: {missing}"
