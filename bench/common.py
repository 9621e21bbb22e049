"""Benchmark plumbing: every benchmark merges its figures into bench/results.json."""

from __future__ import annotations

import json
import statistics
from collections.abc import Sequence
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results.json"


def record(figures: dict[str, tuple[float, str]], path: Path = RESULTS) -> None:
    """Merge {"name": (value, unit)} into the results file and print each figure."""
    data = json.loads(path.read_text()) if path.exists() else {}
    for name, (value, unit) in figures.items():
        data[name] = {"value": round(float(value), 6), "unit": unit}
        print(f"  {name:45s} {value:14.4f} {unit}")
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")


def median(xs: Sequence[float]) -> float:
    return float(statistics.median(xs))


def percentile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    if not s:
        return float("nan")
    k = min(len(s) - 1, max(0, int(round(q / 100.0 * (len(s) - 1)))))
    return float(s[k])
