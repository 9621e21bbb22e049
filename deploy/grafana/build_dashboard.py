"""Writes dashboards/uvla.json, the Grafana dashboard a vehicle team watches.

`python deploy/grafana/build_dashboard.py` regenerates it after a panel changes here. Every
metric a panel queries is listed in docs/metrics.md (checked by tests/deploy).

One dashboard for one vehicle or a fleet: the `vehicle` selector (a template variable, every
vehicle by default) filters every panel. A vehicle's services are told apart by the `vehicle`
target label of their scrape (the launcher's file_sd targets, the compose scrape configs); the
shore gateway, one process for every vehicle, labels its series `uvla_vehicle`. The first row is
the fleet overview: missions, success and link state per vehicle, and the gateway's share for each.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

DS = {"type": "prometheus", "uid": "uvla-prometheus"}
OUT = Path(__file__).resolve().parent / "dashboards" / "uvla.json"
REPO = Path(__file__).resolve().parents[2]


VEHICLE = 'vehicle=~"$vehicle"'  # the selector, on a vehicle's services' target label
SHORE_PER_VEHICLE = ("uvla_brain_gateway_",)  # one shore process for every vehicle: `uvla_vehicle` series
METRIC = re.compile(r"\b((?:uvla_[a-z0-9_]+)|up)(\{[^}]*\})?(?![a-z0-9_(])")
GROUPING = re.compile(r"\b(?:by|without|on|ignoring)\s*\([^)]*\)")  # label names, not metrics


def by_vehicle(expr: str) -> str:
    """Every metric of `expr` restricted to the selected vehicles."""

    def sub(m: re.Match[str]) -> str:
        name, labels = m.group(1), (m.group(2) or "{}")[1:-1]
        sel = VEHICLE.replace("vehicle", "uvla_vehicle", 1) if name.startswith(SHORE_PER_VEHICLE) else VEHICLE
        return f"{name}{{{sel}{', ' + labels if labels else ''}}}"

    out, at = [], 0
    for g in GROUPING.finditer(expr):
        out += [METRIC.sub(sub, expr[at : g.start()]), g.group(0)]
        at = g.end()
    return "".join([*out, METRIC.sub(sub, expr[at:])])


def q(expr: str, legend: str = "") -> dict:
    return {"expr": by_vehicle(expr), "legendFormat": legend, "datasource": DS}


def p50_p95(metric: str, by: str = "") -> list[dict]:
    grp = f"le{', ' + by if by else ''}"
    tag = f"{{{{{by}}}}} " if by else ""
    return [
        q(f"histogram_quantile(0.5, sum by ({grp}) (rate({metric}_bucket[$__rate_interval])))", f"{tag}p50"),
        q(f"histogram_quantile(0.95, sum by ({grp}) (rate({metric}_bucket[$__rate_interval])))", f"{tag}p95"),
    ]


# (title, kind, unit, targets, width): rows of 24 columns
SUCCESS = (
    'sum by (vehicle) (uvla_cerebellum_missions_total{outcome="success"}) or 0 * sum by (vehicle) '
    "(uvla_cerebellum_missions_total)"
)
ROWS: list[tuple[str, list[tuple[str, str, str, list[dict], int]]]] = [
    (
        "Fleet",
        [
            (
                "Missions per vehicle",
                "stat",
                "none",
                [q("sum by (vehicle, outcome) (uvla_cerebellum_missions_total)", "{{vehicle}} {{outcome}}")],
                6,
            ),
            (
                "Success per vehicle",
                "stat",
                "percentunit",
                [q(f"({SUCCESS}) / sum by (vehicle) (uvla_cerebellum_missions_total)", "{{vehicle}}")],
                5,
            ),
            (
                "Link per vehicle",
                "stat",
                "none",
                [
                    q("max by (vehicle) (uvla_link_surfaced)", "{{vehicle}} surfaced"),
                    q("max by (vehicle, profile) (uvla_link_profile) == 1", "{{vehicle}} {{profile}}"),
                ],
                5,
            ),
            (
                "Step per vehicle",
                "stat",
                "none",
                [q("max by (vehicle) (uvla_cerebellum_step)", "{{vehicle}}")],
                4,
            ),
            (
                "Services up per vehicle",
                "stat",
                "none",
                [q("sum by (vehicle) (uvla_service_up)", "{{vehicle}}")],
                4,
            ),
            (
                "Shore gateway: plans per vehicle",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (uvla_vehicle, outcome) (rate(uvla_brain_gateway_plans_total[$__rate_interval]))",
                        "{{uvla_vehicle}} {{outcome}}",
                    )
                ],
                8,
            ),
            (
                "Shore gateway: queue per vehicle",
                "timeseries",
                "none",
                [
                    q("max by (uvla_vehicle) (uvla_brain_gateway_queue_depth)", "{{uvla_vehicle}} waiting"),
                    q(
                        "sum by (uvla_vehicle, reason) (increase(uvla_brain_gateway_rejected_total[$__rate_interval]))",
                        "{{uvla_vehicle}} turned away ({{reason}})",
                    ),
                ],
                8,
            ),
            (
                "Shore gateway: plan latency per vehicle",
                "timeseries",
                "s",
                p50_p95("uvla_brain_gateway_plan_seconds", "uvla_vehicle"),
                8,
            ),
        ],
    ),
    (
        "Mission",
        [
            ("Mission step", "stat", "none", [q("uvla_cerebellum_step", "step")], 4),
            (
                "Missions ended",
                "stat",
                "none",
                [q("sum by (outcome) (uvla_cerebellum_missions_total)", "{{outcome}}")],
                6,
            ),
            (
                "Plans (shore brain)",
                "timeseries",
                "none",
                [
                    q(
                        "sum by (outcome) (increase(uvla_cerebellum_plans_total[$__rate_interval]))",
                        "received {{outcome}}",
                    ),
                    q(
                        "sum by (reason) (increase(uvla_cerebellum_plan_requests_total[$__rate_interval]))",
                        "requested {{reason}}",
                    ),
                ],
                7,
            ),
            (
                "Motion commands",
                "timeseries",
                "none",
                [
                    q("sum by (result) (increase(uvla_mpc_commands_total[$__rate_interval]))", "{{result}}"),
                    q("sum(increase(uvla_cerebellum_motion_timeouts_total[$__rate_interval]))", "timed out"),
                ],
                7,
            ),
        ],
    ),
    (
        "Decisions and models",
        [
            (
                "Decision rate",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (decision) (rate(uvla_cerebellum_decisions_total[$__rate_interval]))",
                        "{{decision}}",
                    )
                ],
                6,
            ),
            ("Executor model latency", "timeseries", "s", p50_p95("uvla_cerebellum_model_seconds"), 6),
            ("Cloud brain plan latency", "timeseries", "s", p50_p95("uvla_brain_gateway_plan_seconds"), 6),
            (
                "Bad replies and fallbacks",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (role, kind) (rate(uvla_vlm_bad_replies_total[$__rate_interval]))",
                        "bad {{role}} {{kind}}",
                    ),
                    q(
                        "sum by (reason) (rate(uvla_cerebellum_fallbacks_total[$__rate_interval]))",
                        "fallback {{reason}}",
                    ),
                    q("sum by (kind) (rate(uvla_vlm_failures_total[$__rate_interval]))", "failed {{kind}}"),
                ],
                6,
            ),
        ],
    ),
    (
        "Control",
        [
            ("MPC solve time", "timeseries", "s", p50_p95("uvla_mpc_solve_seconds"), 8),
            (
                "MPC health",
                "timeseries",
                "ops",
                [
                    q("rate(uvla_mpc_solver_failures_total[$__rate_interval])", "solver failures"),
                    q(
                        "rate(uvla_mpc_saturated_steps_total[$__rate_interval])",
                        "saturated steps (thrust limit)",
                    ),
                    q("rate(uvla_mpc_watchdog_trips_total[$__rate_interval])", "watchdog trips"),
                ],
                8,
            ),
            (
                "Control loop",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (source) (rate(uvla_mpc_steps_total[$__rate_interval]))",
                        "mpc answers {{source}}",
                    ),
                    q("rate(uvla_sim_steps_total[$__rate_interval])", "sim steps"),
                    q("uvla_sim_rtf", "real-time factor"),
                ],
                8,
            ),
        ],
    ),
    (
        "Link",
        [
            ("Surfaced", "stat", "none", [q("uvla_link_surfaced", "surfaced")], 4),
            ("Link queue", "timeseries", "none", [q("uvla_link_queue_depth", "{{direction}}")], 7),
            (
                "Link drops",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (direction, reason) (rate(uvla_link_dropped_total[$__rate_interval]))",
                        "{{direction}} {{reason}}",
                    )
                ],
                6,
            ),
            ("Link latency", "timeseries", "s", p50_p95("uvla_link_latency_seconds", "direction"), 7),
        ],
    ),
    (
        "Vision",
        [
            (
                "Frame rate",
                "timeseries",
                "fps",
                [
                    q("sum(rate(uvla_camera_frames_total[$__rate_interval]))", "camera"),
                    q("rate(uvla_enhance_frames_total[$__rate_interval])", "enhanced"),
                    q("rate(uvla_enhance_frames_dropped_total[$__rate_interval])", "enhance dropped"),
                ],
                8,
            ),
            (
                "Frame processing time",
                "timeseries",
                "s",
                p50_p95("uvla_camera_render_seconds") + p50_p95("uvla_enhance_process_seconds"),
                8,
            ),
            (
                "Frame problems",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (reason) (rate(uvla_enhance_frames_rejected_total[$__rate_interval]))",
                        "rejected {{reason}}",
                    ),
                    q(
                        "rate(uvla_cerebellum_stale_frames_total[$__rate_interval])",
                        "decided on a stale frame",
                    ),
                ],
                8,
            ),
        ],
    ),
    (
        "Sonar and collision guard",
        [
            (
                "Sonar ping rate",
                "timeseries",
                "ops",
                [
                    q("sum by (source) (rate(uvla_sonar_pings_total[$__rate_interval]))", "pings {{source}}"),
                    q("rate(uvla_sonar_images_total[$__rate_interval])", "fan images"),
                ],
                6,
            ),
            (
                "Guard interventions",
                "timeseries",
                "none",
                [
                    q(
                        "sum by (direction) (increase(uvla_cerebellum_guard_interventions_total[$__rate_interval]))",
                        "held {{direction}}",
                    )
                ],
                6,
            ),
            (
                "Nearest sonar return ahead",
                "timeseries",
                "m",
                [q("uvla_cerebellum_sonar_nearest_ahead_m", "ahead")],
                6,
            ),
            (
                "Sonar device problems",
                "timeseries",
                "ops",
                [
                    q("rate(uvla_sonar_device_timeouts_total[$__rate_interval])", "timeouts"),
                    q("sum by (kind) (rate(uvla_sonar_device_errors_total[$__rate_interval]))", "{{kind}}"),
                ],
                6,
            ),
        ],
    ),
    (
        "Services",
        [
            ("Service up", "stat", "none", [q('up{job!="prometheus"}', "{{job}}")], 12),
            (
                "Bus rejects and drops",
                "timeseries",
                "ops",
                [
                    q(
                        "sum by (key, reason) (rate(uvla_messages_rejected_total[$__rate_interval]))",
                        "rejected {{key}} {{reason}}",
                    ),
                    q(
                        "sum by (key) (rate(uvla_messages_dropped_total[$__rate_interval]))",
                        "dropped {{key}}",
                    ),
                ],
                12,
            ),
            (
                "Service versions",
                "stat",
                "none",
                [
                    q(
                        "max by (uvla_service, uvla_vehicle, version) (uvla_service_info)",
                        "{{uvla_service}} {{version}} ({{uvla_vehicle}})",
                    )
                ],
                24,
            ),
        ],
    ),
]


# Panels for metrics that the services may not define yet: each is added to its row once the code
# defines every metric it queries (regenerate the dashboard after adding one).
OPTIONAL: dict[str, list[tuple[tuple[str, ...], tuple[str, str, str, list[dict], int]]]] = {
    "Mission": [
        (
            ("uvla_cerebellum_sub_task_index",),
            ("Sub-task", "stat", "none", [q("uvla_cerebellum_sub_task_index", "sub-task")], 4),
        ),
    ],
    "Control": [
        (
            ("uvla_mpc_tracking_error",),
            ("MPC tracking error", "timeseries", "none", [q("uvla_mpc_tracking_error", "tracking error")], 8),
        ),
        (
            ("uvla_mpc_thrust_effort_ratio",),
            (
                "Thruster effort",
                "timeseries",
                "percentunit",
                [q("uvla_mpc_thrust_effort_ratio", "effort")],
                8,
            ),
        ),
    ],
    "Link": [
        (
            ("uvla_link_profile",),
            ("Link profile", "stat", "none", [q("uvla_link_profile == 1", "{{profile}}")], 4),
        ),
    ],
    "Vision": [
        (
            ("uvla_enhance_uiqm", "uvla_enhance_uciqe"),
            (
                "Image quality",
                "timeseries",
                "none",
                [q("uvla_enhance_uiqm", "UIQM"), q("uvla_enhance_uciqe", "UCIQE")],
                8,
            ),
        ),
    ],
}


VEHICLE_VARIABLE = {
    "name": "vehicle",
    "label": "vehicle",
    "type": "query",
    "datasource": DS,
    # The vehicles whose cerebellum is scraped (the shore's processes carry no vehicle of their own).
    "definition": 'label_values(uvla_service_info{uvla_service="cerebellum"}, vehicle)',
    "query": {
        "query": 'label_values(uvla_service_info{uvla_service="cerebellum"}, vehicle)',
        "refId": "vehicles",
    },
    "refresh": 2,  # on time range change: a vehicle that joins shows up
    "multi": True,
    "includeAll": True,
    "allValue": ".*",
    "current": {"selected": True, "text": ["All"], "value": ["$__all"]},
    "sort": 1,
}


def defined_metrics() -> set[str]:
    """Metric names the code defines (string literals passed to a prometheus_client constructor)."""
    pat = re.compile(r"\b(?:Counter|Gauge|Histogram|Summary)\(\s*\"(uvla_[a-z0-9_]+)\"")
    names: set[str] = set()
    for root in ("services", "shared"):
        for path in (REPO / root).rglob("*.py"):
            names.update(pat.findall(path.read_text(errors="replace")))
    return names


def panel(pid: int, title: str, kind: str, unit: str, targets: list[dict], x: int, y: int, w: int) -> dict:
    out: dict = {
        "id": pid,
        "type": kind,
        "title": title,
        "datasource": DS,
        "gridPos": {"x": x, "y": y, "w": w, "h": 7},
        "fieldConfig": {"defaults": {"unit": unit}, "overrides": []},
        "targets": [dict(t, refId=chr(ord("A") + i)) for i, t in enumerate(targets)],
        "options": {},
    }
    if kind == "stat" and title == "Service up":
        out["fieldConfig"]["defaults"]["mappings"] = [
            {
                "type": "value",
                "options": {"0": {"text": "DOWN", "color": "red"}, "1": {"text": "UP", "color": "green"}},
            }
        ]
        out["fieldConfig"]["defaults"]["color"] = {"mode": "thresholds"}
        out["fieldConfig"]["defaults"]["thresholds"] = {
            "mode": "absolute",
            "steps": [{"color": "red", "value": None}, {"color": "green", "value": 1}],
        }
    return out


def dashboard(defined: set[str] | None = None) -> dict:
    defined = defined_metrics() if defined is None else defined
    panels, pid, y = [], 1, 0
    for row_title, base_row in ROWS:
        row = list(base_row) + [p for needs, p in OPTIONAL.get(row_title, []) if set(needs) <= defined]
        panels.append(
            {
                "id": pid,
                "type": "row",
                "title": row_title,
                "collapsed": False,
                "gridPos": {"x": 0, "y": y, "w": 24, "h": 1},
                "panels": [],
            }
        )
        pid, y, x = pid + 1, y + 1, 0
        for title, kind, unit, targets, w in row:
            if x + w > 24:  # wrap onto a new line of the row
                x, y = 0, y + 7
            panels.append(panel(pid, title, kind, unit, targets, x, y, w))
            pid, x = pid + 1, x + w
        y += 7
    return {
        "uid": "uvla-vehicle",
        "title": "UnderwaterVLA — vehicle and fleet",
        "tags": ["uvla"],
        "timezone": "utc",
        "schemaVersion": 39,
        "version": 1,
        "refresh": "5s",
        "time": {"from": "now-30m", "to": "now"},
        "templating": {"list": [VEHICLE_VARIABLE]},
        "annotations": {"list": []},
        "panels": panels,
    }


if __name__ == "__main__":
    OUT.write_text(json.dumps(dashboard(), indent=2) + "\n")
    print(f"wrote {OUT}")
