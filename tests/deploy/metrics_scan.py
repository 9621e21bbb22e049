"""Every Prometheus metric the code defines, found by parsing the source (no imports, no guessing).

`python -m tests.deploy.metrics_scan` prints the table of docs/metrics.md; the tests check that the
document, the Grafana dashboard and the alert rules agree with the code.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
KINDS = {
    "Counter": "counter",
    "Gauge": "gauge",
    "Histogram": "histogram",
    "Summary": "summary",
    "Info": "info",
    "Enum": "stateset",
}
# Series Prometheus itself adds for every scrape target.
PROMETHEUS_BUILTINS = {"up": "1 when the last scrape of the target succeeded (Prometheus adds it)"}
SUFFIXES = ("_bucket", "_sum", "_count", "_created", "_info")


@dataclass(frozen=True)
class Metric:
    name: str
    kind: str
    help: str
    labels: tuple[str, ...]
    source: str  # file relative to the repo


def _const_str(node: ast.AST | None) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr) or node is None:
        return None
    return None


def scan(roots: tuple[str, ...] = ("shared", "services")) -> list[Metric]:
    found: dict[str, Metric] = {}
    for root in roots:
        for path in sorted((REPO / root).rglob("*.py")):
            try:
                tree = ast.parse(path.read_text(), str(path))
            except SyntaxError:
                continue  # a file being written by someone else; the next scan sees it
            for node in ast.walk(tree):
                if not isinstance(node, ast.Call):
                    continue
                fn = node.func
                fname = (
                    fn.id if isinstance(fn, ast.Name) else fn.attr if isinstance(fn, ast.Attribute) else ""
                )
                if fname not in KINDS or not node.args:
                    continue
                name = _const_str(node.args[0])
                if not name or not name.startswith("uvla_"):
                    continue
                help_text = _const_str(node.args[1]) if len(node.args) > 1 else None
                labels: tuple[str, ...] = ()
                label_node = node.args[2] if len(node.args) > 2 else None
                for kw in node.keywords:
                    if kw.arg == "labelnames":
                        label_node = kw.value
                    if kw.arg == "documentation":
                        help_text = _const_str(kw.value)
                if isinstance(label_node, (ast.List, ast.Tuple)):
                    labels = tuple(s for s in (_const_str(e) for e in label_node.elts) if s)
                found.setdefault(
                    name,
                    Metric(name, KINDS[fname], help_text or "", labels, str(path.relative_to(REPO))),
                )
    return sorted(found.values(), key=lambda m: m.name)


def base_name(series: str) -> str:
    """A series name as exposed (x_bucket, x_sum, ...) -> the metric's name in the code."""
    for suffix in SUFFIXES:
        if series.endswith(suffix):
            return series[: -len(suffix)]
    return series


def documented_names(md: str) -> set[str]:
    """Metric names in the first column of the table in docs/metrics.md."""
    return set(re.findall(r"^\|\s*`([a-z_:][a-z0-9_:]*)`\s*\|", md, re.M))


def table(metrics: list[Metric]) -> str:
    rows = ["| metric | type | labels | meaning | defined in |", "| --- | --- | --- | --- | --- |"]
    for m in metrics:
        labels = ", ".join(f"`{x}`" for x in m.labels) or "—"
        rows.append(f"| `{m.name}` | {m.kind} | {labels} | {m.help} | `{m.source}` |")
    for name, meaning in PROMETHEUS_BUILTINS.items():
        rows.append(f"| `{name}` | gauge | `job`, `instance` | {meaning} | Prometheus |")
    return "\n".join(rows)


INTRO = """# Metrics

Every service serves Prometheus metrics on its `metrics_port` (`/metrics`; the compose files use
9101-9110 and `metrics_host = "0.0.0.0"`, see deploy/prometheus/). Names follow the Prometheus
conventions: the `uvla_` prefix, base units (`_seconds`, `_bytes`, `_m`), `_total` for counters.
Histograms are also exposed as `<name>_bucket`, `<name>_sum` and `<name>_count`; counters as
`<name>_created`. Metrics defined in `shared/` exist in every service process; the `uvla_service`
label of `uvla_service_up` and Prometheus's `job` label name the process. No metric label is named
like a target label of the scrape configs (`job`, `instance`, `service`, `vehicle`, `side`):
Prometheus would rename it to `exported_<label>`.

The dashboard (deploy/grafana/dashboards/uvla.json) and the alert rules
(deploy/prometheus/alerts.yml) use only names from this table; tests/deploy checks that the table
matches the code. Regenerate it with `python -m tests.deploy.metrics_scan --write`.

"""


def document(metrics: list[Metric]) -> str:
    return INTRO + table(metrics) + "\n"


if __name__ == "__main__":
    import sys

    if "--write" in sys.argv:
        out = REPO / "docs" / "metrics.md"
        out.write_text(document(scan()))
        print(f"wrote {out}")
    else:
        print(table(scan()))
