"""Prometheus scrape configs, alert rules, the Grafana dashboard and docs/metrics.md agree with
each other, with the compose files and with the metrics the code defines."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from tests.deploy.compose_support import COMPOSE_FILES, DEPLOY, container_to_host, is_uvla, resolved
from tests.deploy.metrics_scan import PROMETHEUS_BUILTINS, base_name, documented_names, scan, table
from tests.support import REPO

DASHBOARD = DEPLOY / "grafana" / "dashboards" / "uvla.json"
METRICS_MD = REPO / "docs" / "metrics.md"
# PromQL words that are not metric names.
PROMQL_WORDS = {
    "sum",
    "by",
    "without",
    "rate",
    "increase",
    "irate",
    "histogram_quantile",
    "avg",
    "max",
    "min",
    "count",
    "le",
    "on",
    "ignoring",
    "group_left",
    "group_right",
    "and",
    "or",
    "unless",
    "offset",
    "bool",
    "topk",
    "bottomk",
    "abs",
    "delta",
    "deriv",
    "time",
    "vector",
    "scalar",
    "clamp_min",
    "clamp_max",
    "label_replace",
}


def metric_names(expr: str) -> set[str]:
    """Metric names used by a PromQL expression (label matchers, ranges and strings removed)."""
    expr = re.sub(r'"[^"]*"', '""', expr)
    expr = re.sub(r"\{[^}]*\}", "", expr)
    expr = re.sub(r"\[[^\]]*\]", "", expr)
    expr = re.sub(r"\b(by|without|on|ignoring)\s*\([^)]*\)", "", expr)
    words = set(re.findall(r"\b([a-zA-Z_:][a-zA-Z0-9_:]*)\b", expr))
    return {w for w in words if w not in PROMQL_WORDS and not w.startswith("$")}


def dashboard_exprs() -> list[tuple[str, str]]:
    dash = json.loads(DASHBOARD.read_text())
    out = []
    for p in dash["panels"]:
        for t in p.get("targets", []):
            out.append((p["title"], t["expr"]))
    return out


def alert_exprs() -> list[tuple[str, str]]:
    rules = yaml.safe_load((DEPLOY / "prometheus" / "alerts.yml").read_text())
    return [(r["alert"], r["expr"]) for g in rules["groups"] for r in g["rules"]]


def test_metric_name_extraction_is_not_trivially_empty() -> None:
    assert metric_names(
        'histogram_quantile(0.95, sum by (le) (rate(uvla_mpc_solve_seconds_bucket{job="mpc"}[1m])))'
    ) == {"uvla_mpc_solve_seconds_bucket"}
    assert metric_names('up{job!="prometheus"} == 0') == {"up"}


def test_docs_metrics_table_lists_exactly_the_metrics_the_code_defines() -> None:
    code = {m.name for m in scan()}
    assert len(code) > 20
    documented = documented_names(METRICS_MD.read_text())
    missing = sorted(code - documented)
    stale = sorted(documented - code - set(PROMETHEUS_BUILTINS))
    assert not missing, (
        f"metrics not in docs/metrics.md (regenerate with python -m tests.deploy.metrics_scan): {missing}"
    )
    assert not stale, f"docs/metrics.md lists metrics no code defines: {stale}"


def test_metric_names_follow_prometheus_conventions() -> None:
    for m in scan():
        assert re.fullmatch(r"uvla_[a-z0-9_]+", m.name), m.name
        if m.kind == "counter":
            assert m.name.endswith("_total"), f"counter {m.name} ({m.source}) must end in _total"
        else:
            assert not m.name.endswith("_total"), f"{m.kind} {m.name} ({m.source}) must not end in _total"
        for bad in ("_ms", "_milliseconds", "_kb", "_mb", "_percent"):
            assert bad not in m.name, f"{m.name}: use base units (seconds, bytes, ratios)"


@pytest.mark.parametrize("source", ["dashboard", "alerts"])
def test_every_queried_metric_is_documented(source: str) -> None:
    documented = documented_names(METRICS_MD.read_text())
    exprs = dashboard_exprs() if source == "dashboard" else alert_exprs()
    assert exprs
    for title, expr in exprs:
        names = metric_names(expr)
        assert names, f"{title}: no metric in {expr!r}"
        for n in names:
            assert n in documented or base_name(n) in documented, (
                f"{source} '{title}' queries {n}, not in docs/metrics.md"
            )


def test_dashboard_has_the_panels_a_vehicle_team_watches() -> None:
    dash = json.loads(DASHBOARD.read_text())
    assert dash["uid"] and dash["panels"]
    ids = [p["id"] for p in dash["panels"]]
    assert len(ids) == len(set(ids))
    all_exprs = " ".join(e for _, e in dashboard_exprs())
    wanted = {
        "mission state": "uvla_cerebellum_missions_total",
        "decision rate": "uvla_cerebellum_decisions_total",
        "model latency": "uvla_cerebellum_model_seconds_bucket",
        "bad replies": "uvla_vlm_bad_replies_total",
        "fallbacks": "uvla_cerebellum_fallbacks_total",
        "MPC solve time": "uvla_mpc_solve_seconds_bucket",
        "link queue": "uvla_link_queue_depth",
        "link drops": "uvla_link_dropped_total",
        "frame rate": "uvla_camera_frames_total",
        "service up/down": "up{",
    }
    for what, needle in wanted.items():
        assert needle in all_exprs, f"dashboard lacks {what} ({needle})"
    ds_uid = yaml.safe_load(
        (DEPLOY / "grafana" / "provisioning" / "datasources" / "prometheus.yaml").read_text()
    )["datasources"][0]["uid"]
    for p in dash["panels"]:
        if p["type"] != "row":
            assert p["datasource"]["uid"] == ds_uid, p["title"]
            assert p["gridPos"]["x"] + p["gridPos"]["w"] <= 24, p["title"]


def test_committed_dashboard_is_what_the_generator_writes() -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "build_dashboard", DEPLOY / "grafana" / "build_dashboard.py"
    )
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert json.loads(DASHBOARD.read_text()) == mod.dashboard()


def _scrape_targets(prom_config: Path) -> dict[str, set[str]]:
    cfg = yaml.safe_load(prom_config.read_text())
    return {
        j["job_name"]: {t for sc in j.get("static_configs", []) for t in sc["targets"]}
        for j in cfg["scrape_configs"]
    }


@pytest.mark.parametrize("name", sorted(COMPOSE_FILES))
def test_prometheus_scrapes_every_service_of_the_compose_file(name: str, tmp_path: Path) -> None:
    stack: dict[str, Any] = resolved(COMPOSE_FILES[name], env={"UVLA_SECRETS_DIR": str(tmp_path)})
    services = stack["services"]
    prom = services["prometheus"]
    host = container_to_host(prom, "/etc/prometheus/prometheus.yml")
    assert host is not None and host.is_file()
    jobs = _scrape_targets(host)
    uvla = {n: s for n, s in services.items() if is_uvla(s)}
    assert uvla
    for svc_name, svc in uvla.items():
        port = svc["healthcheck"]["test"][-1]  # the metrics port, cross-checked with the TOML in test_compose
        assert jobs.get(svc_name) == {f"{svc_name}:{port}"}, f"{name}: no scrape job for {svc_name}:{port}"
    extra = set(jobs) - set(uvla) - {"prometheus"}
    assert not extra, f"{name}: scrape jobs for services not in the compose file: {extra}"


def _promtool() -> str:
    exe = shutil.which("promtool")
    assert exe, "promtool is not installed (Debian package prometheus; .ci/run installs it)"
    return exe


def test_promtool_accepts_the_scrape_configs_and_rules() -> None:
    files = sorted((DEPLOY / "prometheus").glob("*.yml"))
    configs = [f for f in files if f.name != "alerts.yml"]
    out = subprocess.run([_promtool(), "check", "config", *map(str, configs)], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    out = subprocess.run(
        [_promtool(), "check", "rules", str(DEPLOY / "prometheus" / "alerts.yml")],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "SUCCESS" in out.stdout


def test_metrics_table_generator_output_is_in_the_doc() -> None:
    assert table(scan()).splitlines()[0] in METRICS_MD.read_text()


def _target_labels() -> dict[str, str]:
    """Labels a scraped series gets from its target, and where each comes from."""
    from services.launcher.stack import Stack
    from services.launcher.supervisor import Child, Launcher, LaunchOptions

    out = {"job": "Prometheus", "instance": "Prometheus"}
    for cfg_path in sorted((DEPLOY / "prometheus").glob("*.yml")):
        if cfg_path.name == "alerts.yml":
            continue
        cfg = yaml.safe_load(cfg_path.read_text())
        for name in cfg.get("global", {}).get("external_labels") or {}:
            out[name] = f"{cfg_path.name} external_labels"
        for job in cfg["scrape_configs"]:
            for sc in job.get("static_configs", []):
                for name in sc.get("labels") or {}:
                    out[name] = f"{cfg_path.name} static_configs"
            for rc in job.get("relabel_configs", []):
                if "target_label" in rc:
                    out[rc["target_label"]] = f"{cfg_path.name} relabel_configs"
    # The file_sd targets `uvla up --prometheus-targets` writes for deploy/prometheus/local.yml.
    targets = Path(__import__("tempfile").mkdtemp()) / "targets.json"
    launcher = Launcher(
        Stack(router_listen="tcp/127.0.0.1:0", services=()), LaunchOptions(prometheus_targets=str(targets))
    )
    launcher.children["sim"] = Child(name="sim", argv=[], health="sim", metrics_port=9101)
    launcher._write_targets()
    for group in json.loads(targets.read_text()):
        for name in group["labels"]:
            out[name] = "the launcher's file_sd targets"
    return out


def test_no_metric_label_clashes_with_a_target_label() -> None:
    """A metric label named like a target label comes out as `exported_<label>` (and the target's
    value wins), so the dashboards would group by the wrong one."""
    targets = _target_labels()
    assert {"job", "instance", "service", "vehicle"} <= set(targets)
    clashes = [
        f"{m.name}{{{lbl}}} ({m.source}) vs {targets[lbl]}"
        for m in scan()
        for lbl in m.labels
        if lbl in targets
    ]
    assert not clashes, "metric labels that Prometheus would rename to exported_*:\n" + "\n".join(clashes)
