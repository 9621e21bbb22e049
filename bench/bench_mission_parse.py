"""Mission parsing on text its author did not write (tests/data/missions/, issue 22).

- mission_parse_accuracy: slot accuracy (`shared.mission_spec.slot_score`, summed) on the held-out
  test.jsonl, by the default parser (the grammar alone); target >= 0.95.
- mission_refusal_rate_ood: the fraction of ood.jsonl refused; target >= 0.95.
- mission_parse_accuracy_dev: the same on dev.jsonl (the parser's developer read it).
- mission_parse_ms_p50: the parse cost per mission (median over the corpora).
- The same with the optional sentence encoder reading unknown words (`_encoder` suffix), where it is
  installed, with its cost: ms per mission, the model's size on disk and the memory it adds.
- mission_parse_accuracy_dev_dropout(_encoder): dev, with a fifth of the lexicon's synonyms (objects,
  ranks, verbs) taken out in turn (5 folds): how well each reads words its lexicon lacks, as the
  held-out text will have. This, on dev only, is what chose between the two.

The per-category accuracy is printed, so failing categories can be named without reading lines.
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
from services.heuristic_vlm.grammar import Parse, Resolver, Vocabulary, parse
from shared.mission_spec import MissionSpec, slot_score

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "missions"
DROPOUT_CATEGORIES = ("KIND", "RANK", "GO", "REACH", "AVOID", "CONTACT")
CANONICAL = {"pillar", "buoy", "board", "gate", "nearest", "farthest", "leftmost", "rightmost", "middle", "go",
             "reach", "avoid", "touch"}  # fmt: skip


def _rows(name: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (DATA / name).read_text().splitlines() if line.strip()]


def accuracy(rows: list[dict[str, Any]], vocab: Vocabulary, resolve: Resolver | None,
             times_ms: list[float] | None = None) -> tuple[float, dict[str, float]]:  # fmt: skip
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


def refusal_rate(rows: list[dict[str, Any]], vocab: Vocabulary, resolve: Resolver | None,
                 times_ms: list[float] | None = None) -> tuple[float, dict[str, float]]:  # fmt: skip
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
    words = sorted(p[0] for p, c in full.items() if len(p) == 1 and p[0].isalpha() and p[0] not in CANONICAL
                   and c.keys() & set(DROPOUT_CATEGORIES))  # fmt: skip
    folds = []
    for fold in range(k):
        drop = {w for w in words if int(hashlib.md5(w.encode()).hexdigest(), 16) % k == fold}
        idx = {p: c for p, c in full.items() if not (len(p) == 1 and p[0] in drop)}
        folds.append(Vocabulary(idx, frozenset(Vocabulary.default().correctable - drop)))
    return folds


def _show(name: str, parts: dict[str, float]) -> None:
    print(f"  {name}: " + ", ".join(f"{k} {v:.3f}" for k, v in parts.items()))


def main() -> None:
    dev, test, ood = _rows("dev.jsonl"), _rows("test.jsonl"), _rows("ood.jsonl")
    vocab = Vocabulary.default()
    figures: dict[str, tuple[float, str]] = {}
    ms: list[float] = []
    acc, parts = accuracy(test, vocab, None, ms)
    _show("test by category", parts)
    figures["mission_parse_accuracy"] = (acc, "fraction")
    rate, parts = refusal_rate(ood, vocab, None, ms)
    _show("ood refused by reason", parts)
    figures["mission_refusal_rate_ood"] = (rate, "fraction")
    figures["mission_parse_accuracy_dev"] = (accuracy(dev, vocab, None, ms)[0], "fraction")
    figures["mission_parse_ms_p50"] = (statistics.median(ms), "ms")
    folds = dropout_folds()
    figures["mission_parse_accuracy_dev_dropout"] = (statistics.mean(accuracy(dev, v, None)[0] for v in folds), "fraction")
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
        ms = []
        acc, parts = accuracy(test, vocab, nearest, ms)
        _show("test by category, with the encoder", parts)
        figures["mission_parse_accuracy_encoder"] = (acc, "fraction")
        rate, parts = refusal_rate(ood, vocab, nearest, ms)
        _show("ood refused by reason, with the encoder", parts)
        figures["mission_refusal_rate_ood_encoder"] = (rate, "fraction")
        figures["mission_parse_accuracy_dev_encoder"] = (accuracy(dev, vocab, nearest, ms)[0], "fraction")
        figures["mission_parse_ms_p50_encoder"] = (statistics.median(ms), "ms")
        figures["mission_parse_ms_mean_encoder"] = (statistics.mean(ms), "ms")
        fold_acc = []
        for v in folds:
            fold_acc.append(accuracy(dev, v, NearestWord(enc, DEFAULT_THRESHOLD, v.index))[0])
        figures["mission_parse_accuracy_dev_dropout_encoder"] = (statistics.mean(fold_acc), "fraction")
    record(figures)


if __name__ == "__main__":
    main()
