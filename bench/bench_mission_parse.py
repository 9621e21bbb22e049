"""Mission parsing on text its author did not write (tests/data/missions/, issue 22).

- mission_parse_accuracy: slot accuracy (`shared.mission_spec.slot_score`, summed) on the held-out
  test.jsonl, by the default parser (the grammar alone); target >= 0.95.
- mission_refusal_rate_ood: the fraction of ood.jsonl refused; target >= 0.95.
- mission_parse_accuracy_dev, _dev2, mission_refusal_rate_ood_dev: the same on the development corpora
  (the parser's developer read them; dev2 and ood_dev were written by someone who had not read the
  parser, so the grammar's figures on them *before* it was tuned to them were its honest estimate).
- mission_parse_ms_p50: the parse cost per mission (median over all the corpora), with the English
  dictionary already loaded; mission_parse_dictionary_load_s: its one-off load, on the first unknown word.
- The same with the optional sentence encoder reading unknown words (`_encoder` suffix), where it is
  installed, with its cost: ms per mission, the model's size on disk and the memory it adds.
- mission_parse_accuracy_dev_dropout, _dev2_dropout, mission_refusal_rate_ood_dev_dropout (and
  `_encoder`): the development corpora with a fifth of the lexicon's synonyms (objects, ranks, verbs)
  taken out in turn (5 folds): how well each reads words its lexicon lacks, as held-out text will have,
  and whether reading them lets out-of-domain text through. This, on the development corpora only, is
  what chooses between the two.

The per-category figures are printed, so failing categories can be named without reading lines.
"""

from __future__ import annotations

import hashlib
import json
import resource
import statistics
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

from bench.common import record
from services.heuristic_vlm import lexicon
from services.heuristic_vlm.encoder import (
    DEFAULT_THRESHOLD,
    EncoderUnavailable,
    NearestWord,
    SentenceEncoder,
    model_dir,
)
from services.heuristic_vlm.grammar import Parse, Resolver, Vocabulary, english_words, parse
from shared.mission_spec import MissionSpec, slot_score

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "missions"
DROPOUT_CATEGORIES = ("KIND", "RANK", "GO", "REACH", "AVOID", "CONTACT")
CANONICAL = {
    "pillar",
    "buoy",
    "board",
    "gate",
    "nearest",
    "farthest",
    "leftmost",
    "rightmost",
    "middle",
    "go",
    "reach",
    "avoid",
    "touch",
}


def _rows(name: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (DATA / name).read_text().splitlines() if line.strip()]


def accuracy(
    rows: list[dict[str, Any]],
    vocab: Vocabulary,
    resolve: Resolver | None,
    times_ms: list[float] | None = None,
) -> tuple[float, dict[str, float]]:
    """(slot accuracy, per category)."""
    right = total = 0
    by_kind: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for row in rows:
        t0 = time.perf_counter()
        got = parse(row["text"], vocab, resolve).spec
        if times_ms is not None:
            times_ms.append((time.perf_counter() - t0) * 1e3)
        r, t = slot_score(MissionSpec.from_json(row["expected"]), got)
        right, total = right + r, total + t
        by_kind[row["kind"]][0] += r
        by_kind[row["kind"]][1] += t
    return right / total, {k: r / t for k, (r, t) in sorted(by_kind.items())}


def refusal_rate(
    rows: list[dict[str, Any]],
    vocab: Vocabulary,
    resolve: Resolver | None,
    times_ms: list[float] | None = None,
) -> tuple[float, dict[str, float]]:
    by_why: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for row in rows:
        t0 = time.perf_counter()
        p: Parse = parse(row["text"], vocab, resolve)
        if times_ms is not None:
            times_ms.append((time.perf_counter() - t0) * 1e3)
        by_why[row["why"]][0] += p.spec is None
        by_why[row["why"]][1] += 1
    n = sum(t for _, t in by_why.values())
    return sum(r for r, _ in by_why.values()) / n, {k: r / t for k, (r, t) in sorted(by_why.items())}


def dropout_folds(k: int = 5) -> list[Vocabulary]:
    """The lexicon with a k-th of its single-word synonyms taken out, for each of k folds."""
    full = lexicon.index()
    words = sorted(
        p[0]
        for p, c in full.items()
        if len(p) == 1 and p[0].isalpha() and p[0] not in CANONICAL and c.keys() & set(DROPOUT_CATEGORIES)
    )
    folds = []
    for fold in range(k):
        drop = {w for w in words if int(hashlib.md5(w.encode()).hexdigest(), 16) % k == fold}
        idx = {p: c for p, c in full.items() if not (len(p) == 1 and p[0] in drop)}
        folds.append(Vocabulary(idx, frozenset(Vocabulary.default().correctable - drop)))
    return folds


def _show(name: str, parts: dict[str, float]) -> None:
    print(f"  {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()))


def _figures(
    suffix: str,
    resolver: Resolver | None,
    folds: list[tuple[Vocabulary, Resolver | None]],
    corpora: dict[str, list[dict[str, Any]]],
) -> dict[str, tuple[float, str]]:
    """The corpus figures of one reader (the grammar alone, or with the encoder)."""
    vocab = Vocabulary.default()
    label = " (with the encoder)" if suffix else ""
    figures: dict[str, tuple[float, str]] = {}
    ms: list[float] = []
    for name, key in (
        ("test", "mission_parse_accuracy"),
        ("dev", "mission_parse_accuracy_dev"),
        ("dev2", "mission_parse_accuracy_dev2"),
    ):
        acc, parts = accuracy(corpora[name], vocab, resolver, ms)
        _show(f"{name} by category{label}", parts)
        figures[key + suffix] = (acc, "fraction")
    for name, key in (("ood", "mission_refusal_rate_ood"), ("ood_dev", "mission_refusal_rate_ood_dev")):
        rate, parts = refusal_rate(corpora[name], vocab, resolver, ms)
        _show(f"{name} refused by reason{label}", parts)
        figures[key + suffix] = (rate, "fraction")
    figures["mission_parse_ms_p50" + suffix] = (statistics.median(ms), "ms")
    figures["mission_parse_ms_mean" + suffix] = (statistics.mean(ms), "ms")
    for name, key in (
        ("dev", "mission_parse_accuracy_dev_dropout"),
        ("dev2", "mission_parse_accuracy_dev2_dropout"),
    ):
        figures[key + suffix] = (
            statistics.mean(accuracy(corpora[name], v, r)[0] for v, r in folds),
            "fraction",
        )
    figures["mission_refusal_rate_ood_dev_dropout" + suffix] = (
        statistics.mean(refusal_rate(corpora["ood_dev"], v, r)[0] for v, r in folds),
        "fraction",
    )
    return figures


def main() -> None:
    corpora = {name: _rows(f"{name}.jsonl") for name in ("dev", "dev2", "test", "ood", "ood_dev")}
    t0 = time.perf_counter()
    english_words()
    figures: dict[str, tuple[float, str]] = {
        "mission_parse_dictionary_load_s": (time.perf_counter() - t0, "s")
    }
    folds = dropout_folds()
    figures |= _figures("", None, [(v, None) for v in folds], corpora)
    try:
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        t0 = time.perf_counter()
        enc = SentenceEncoder()
        nearest = NearestWord(enc, DEFAULT_THRESHOLD)
        figures["encoder_setup_s"] = (time.perf_counter() - t0, "s")
        figures["encoder_rss_mb"] = ((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024, "MB")
        size = sum(f.stat().st_size for f in model_dir().rglob("*") if f.is_file())
        figures["encoder_install_mb"] = (size / 2**20, "MB")
    except EncoderUnavailable as e:
        print(f"  the sentence encoder is not installed ({e}): grammar-only figures")
    else:
        enc_folds: list[tuple[Vocabulary, Resolver | None]] = [
            (v, NearestWord(enc, DEFAULT_THRESHOLD, v.index)) for v in folds
        ]
        figures |= _figures("_encoder", nearest, enc_folds, corpora)
    record(figures)


if __name__ == "__main__":
    main()
