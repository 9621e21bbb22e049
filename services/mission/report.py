"""The mission report, rebuilt from a recording alone (so `uvla replay` gives the same page).

Sections: outcome and why; top-down trajectory over the scenario map with each step's decision;
first-person frames (raw and enhanced) at decision points, as the paper's Fig. 3 (A)-(D), with the
sonar fan the executor was shown beside them when there was a sonar; the plan with its
chain-of-thought and every step's reasoning (and the collision guard's interventions); velocity
against the reference profile; link events.
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from services.recorder.mcap_log import Record, read_recording  # noqa: E402
from shared import keys  # noqa: E402
from shared.frames import FrameError, decode_image  # noqa: E402
from shared.messages import PlanCompact  # noqa: E402
from shared.motion import CYCLE_S, make_profile  # noqa: E402
from shared.plan_text import plan_from_compact  # noqa: E402
from shared.scenario import Scenario, ScenarioError, load_scenario  # noqa: E402
from shared.text import printable  # noqa: E402
from shared.wire import DecodeError, from_plain  # noqa: E402

ARROWS = {"forward": "^", "backward": "v", "left": "<", "right": ">", "hold": "o"}


@dataclass
class MissionData:
    nav: list[dict[str, Any]] = field(default_factory=list)
    decisions: list[dict[str, Any]] = field(default_factory=list)
    motion_cmds: list[tuple[int, dict[str, Any]]] = field(default_factory=list)  # (stamp_ns, cmd)
    episodes: list[dict[str, Any]] = field(default_factory=list)
    plans: list[dict[str, Any]] = field(default_factory=list)
    compact_plans: list[dict[str, Any]] = field(default_factory=list)  # typed plans over a narrow link
    shore_plans: list[dict[str, Any]] = field(
        default_factory=list
    )  # the shore's record: prose, chain-of-thought
    plan_requests: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    link: list[dict[str, Any]] = field(default_factory=list)
    raw_frames: dict[int, bytes] = field(default_factory=dict)
    enhanced_frames: dict[int, bytes] = field(default_factory=dict)
    enhanced_meta: dict[int, dict[str, Any]] = field(default_factory=dict)
    sonar_images: dict[int, bytes] = field(default_factory=dict)  # SonarImage.seq -> JPEG
    sonar_stamps: dict[int, int] = field(default_factory=dict)  # SonarImage.seq -> stamp_ns

    @property
    def episode(self) -> dict[str, Any] | None:
        return self.episodes[-1] if self.episodes else None


def collect(records: list[Record]) -> MissionData:
    d = MissionData()
    images: list[tuple[dict[int, bytes], int, dict[str, Any]]] = []
    seqs: dict[tuple[int, int], int] = {}
    for r in records:
        t = r.registry_topic
        if t is keys.NAV_STATE:
            d.nav.append(r.data)
        elif t is keys.DECISION:
            d.decisions.append(r.data)
        elif t is keys.MOTION_CMD:
            d.motion_cmds.append((r.stamp_ns, r.data))
        elif t is keys.SIM_EPISODE:
            d.episodes.append(r.data)
        elif t is keys.DOWNLINK_PLAN:
            d.plans.append(r.data)
        elif t is keys.DOWNLINK_PLAN_COMPACT:
            d.compact_plans.append(r.data)
        elif t is keys.SHORE_PLAN_RECORD:
            d.shore_plans.append(r.data)
        elif t is keys.UPLINK_PLAN_REQUEST:
            d.plan_requests.append((r.stamp_ns, r.data))
        elif t is keys.LINK_STATE:
            if not d.link or (d.link[-1]["profile"], d.link[-1]["surfaced"]) != (
                r.data["profile"],
                r.data["surfaced"],
            ):
                d.link.append(r.data)
        elif t is keys.CAMERA_RAW:
            seqs[(id(d.raw_frames), int(r.data["stamp_ns"]))] = int(r.data["seq"])
        elif t is keys.CAMERA_ENHANCED:
            d.enhanced_meta[int(r.data["seq"])] = r.data
            seqs[(id(d.enhanced_frames), int(r.data["stamp_ns"]))] = int(r.data["seq"])
        elif t is keys.SONAR_IMAGE:
            d.sonar_stamps[int(r.data["seq"])] = int(r.data["stamp_ns"])
            seqs[(id(d.sonar_images), int(r.data["stamp_ns"]))] = int(r.data["seq"])
        elif (image := r.image_topic) is keys.CAMERA_RAW:
            images.append((d.raw_frames, r.stamp_ns, r.data))
        elif image is keys.CAMERA_ENHANCED:
            images.append((d.enhanced_frames, r.stamp_ns, r.data))
        elif image is keys.SONAR_IMAGE:
            images.append((d.sonar_images, r.stamp_ns, r.data))
    # An image's publish time is its frame's stamp: that pairs it with the frame's seq.
    for into, stamp_ns, data in images:
        into[seqs.get((id(into), stamp_ns), _seq(data))] = base64.b64decode(data["data"])
    return d


def _seq(image_record: dict[str, Any]) -> int:
    """The frame number of a recording made before frame ids were stable ('<topic>#<seq>'), else -1."""
    tail = str(image_record.get("frame_id", "")).rsplit("#", 1)[-1]
    return int(tail) if tail.lstrip("-").isdigit() else -1


def _pose_at(nav: list[dict[str, Any]], stamp_ns: int) -> dict[str, Any] | None:
    best = None
    for n in nav:
        if n["stamp_ns"] > stamp_ns:
            break
        best = n
    return best or (nav[0] if nav else None)


def _decode(jpeg: bytes | None) -> np.ndarray | None:
    """RGB for matplotlib; None for a missing or bad frame (the panel says "no frame")."""
    if not jpeg:
        return None
    try:
        return cv2.cvtColor(decode_image(jpeg), cv2.COLOR_BGR2RGB)
    except FrameError:
        return None


def plot_trajectory(d: MissionData, scenario: Scenario | None, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 6))
    if scenario is not None:
        t = scenario.tank
        if not t.open_water:
            ax.add_patch(
                plt.Rectangle(
                    (t.y_min_m, t.x_min_m),
                    t.y_max_m - t.y_min_m,
                    t.x_max_m - t.x_min_m,
                    fill=False,
                    lw=1.5,
                    color="0.3",
                )
            )
        for o in scenario.objects:
            x, y = o.position_m
            color = np.array(o.color_rgb) / 255.0
            if o.kind in ("pillar", "buoy"):
                ax.add_patch(plt.Circle((y, x), o.radius_m, color=color, ec="k"))
            elif o.kind == "wall" and o.end_m is not None:
                ax.plot([y, o.end_m[1]], [x, o.end_m[0]], color="0.2", lw=3)
            elif o.kind == "board":
                hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
                ax.plot(
                    [y - hy * o.width_m / 2, y + hy * o.width_m / 2],
                    [x - hx * o.width_m / 2, x + hx * o.width_m / 2],
                    color=color,
                    lw=4,
                )
            label = o.id + (f" '{o.letter}'" if o.letter else "")
            if o.id == scenario.success.goal:
                label += " (goal)"
                ax.add_patch(
                    plt.Circle(
                        (y, x), o.radius_m + scenario.success.goal_radius_m, fill=False, ls="--", color="g"
                    )
                )
            if o.id in scenario.success.avoid:
                label += " (avoid)"
            ax.annotate(label, (y, x), textcoords="offset points", xytext=(6, 6), fontsize=8)
    if d.nav:
        xs = [n["position_ned_m"][0] for n in d.nav]
        ys = [n["position_ned_m"][1] for n in d.nav]
        ax.plot(ys, xs, "b-", lw=1.5, label="trajectory")
        ax.plot(ys[0], xs[0], "ks", label="start")
        ax.plot(ys[-1], xs[-1], "r*", ms=12, label="end")
    for dec in d.decisions:
        pose = _pose_at(d.nav, dec["stamp_ns"])
        if pose is None:
            continue
        x, y = pose["position_ned_m"][:2]
        ax.plot(y, x, marker=ARROWS.get(dec["decision"], "."), color="m", ms=6, ls="none")
        ax.annotate(
            str(dec["step"]), (y, x), fontsize=6, color="m", xytext=(3, -8), textcoords="offset points"
        )
    ax.set_xlabel("east y (m)")
    ax.set_ylabel("north x (m)")
    ax.autoscale_view()  # patches alone (a layout drawn without a trajectory) do not rescale the axes
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    if d.nav:
        ax.legend(loc="lower right", fontsize=8)
    ax.set_title(
        "Top-down trajectory and decisions (markers: ^ forward, v backward, < left, > right, o hold)",
        fontsize=8,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def key_decisions(decisions: list[dict[str, Any]], n: int = 4) -> list[dict[str, Any]]:
    """Up to n decision points spread over the mission (first, last and evenly between)."""
    with_frames = [x for x in decisions if x.get("frame_seq", -1) >= 0] or decisions
    if len(with_frames) <= n:
        return with_frames
    idx = sorted({round(i * (len(with_frames) - 1) / (n - 1)) for i in range(n)})
    return [with_frames[i] for i in idx]


def sonar_image_for(d: MissionData, dec: dict[str, Any]) -> bytes | None:
    """The fan the executor was shown at this decision; else the newest published by then."""
    seq = int(dec.get("sonar_image_seq", -1))
    if seq in d.sonar_images:
        return d.sonar_images[seq]
    before = [
        k
        for k, stamp in d.sonar_stamps.items()
        if stamp <= int(dec.get("stamp_ns", 0)) and k in d.sonar_images
    ]
    return d.sonar_images[max(before)] if before else None


def plot_frames(d: MissionData, path: Path) -> list[dict[str, Any]]:
    chosen = key_decisions(d.decisions)
    if not chosen:
        return []
    rows: list[tuple[dict[int, bytes], str]] = [(d.raw_frames, "raw"), (d.enhanced_frames, "enhanced")]
    if d.sonar_images:
        rows.append((d.sonar_images, "sonar"))
    fig, axes = plt.subplots(
        len(rows), len(chosen), figsize=(3.2 * len(chosen), 2.6 * len(rows)), squeeze=False
    )
    for i, dec in enumerate(chosen):
        seq = int(dec.get("frame_seq", -1))
        for row, (frames, label) in enumerate(rows):
            ax = axes[row][i]
            img = _decode(sonar_image_for(d, dec) if label == "sonar" else frames.get(seq))
            if img is not None:
                ax.imshow(img)
            else:
                ax.text(0.5, 0.5, "no frame", ha="center", va="center")
            ax.set_xticks([])
            ax.set_yticks([])
            if row == 0:
                ax.set_title(
                    f"({chr(65 + i)}) step {dec['step']}: {dec['decision']} {dec['velocity']}", fontsize=9
                )
            if i == 0:
                ax.set_ylabel(label)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return chosen


def plot_velocity(d: MissionData, path: Path) -> None:
    if not d.nav:
        return
    t0 = d.nav[0]["stamp_ns"]
    ts = np.array([(n["stamp_ns"] - t0) / 1e9 for n in d.nav])
    u = np.array([n["velocity_body_mps"][0] for n in d.nav])
    r = np.array([n["angular_velocity_body_radps"][2] for n in d.nav])
    u_ref = np.zeros_like(ts)
    r_ref = np.zeros_like(ts)
    for stamp, cmd in d.motion_cmds:
        prof = make_profile(cmd["direction"], cmd["velocity"])
        start = (stamp - t0) / 1e9
        mask = (ts >= start) & (ts < start + CYCLE_S)
        ref = np.array([prof.rate(t - start) for t in ts[mask]])
        if prof.axis == "surge":
            u_ref[mask] = ref
        elif prof.axis == "yaw":
            r_ref[mask] = ref
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a1.plot(ts, u, label="surge u (m/s)")
    a1.plot(ts, u_ref, "--", label="reference")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(ts, r, label="yaw rate r (rad/s)")
    a2.plot(ts, r_ref, "--", label="reference")
    a2.set_xlabel("sim time (s)")
    a2.legend(fontsize=8)
    a2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _scenario(d: MissionData, hint: str) -> Scenario | None:
    name = hint or (d.episode or {}).get("scenario", "")
    if not name:
        return None
    try:
        return load_scenario(name)
    except ScenarioError:
        return None


def write_report(
    mcap_path: Path, out_dir: Path, scenario: str = "", title: str = "", records: list[Record] | None = None
) -> Path:
    """Build the report for a recording (`records`: already read from it); returns the HTML path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    d = collect(read_recording(mcap_path) if records is None else records)
    sc = _scenario(d, scenario)
    plot_trajectory(d, sc, out_dir / "trajectory.png")
    chosen = plot_frames(d, out_dir / "frames.png")
    plot_velocity(d, out_dir / "velocity.png")
    ep = d.episode or {}

    def e(text: str) -> str:  # model and operator text: no control or bidi character reaches the page raw
        return html.escape(printable(text))

    parts = [
        "<!doctype html><meta charset='utf-8'><title>UnderwaterVLA mission report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}td,th{border:1px solid #ccc;padding:3px;"
        "font-size:13px;vertical-align:top}table{border-collapse:collapse}.ok{color:green}.bad{color:#b00}</style>",
        f"<h1>{e(title or 'Mission report')}</h1>",
        f"<p>Scenario <b>{e(str(ep.get('scenario', scenario)))}</b>; recording <code>{e(str(mcap_path))}</code>.</p>",
        f"<h2>Outcome: <span class='{'ok' if ep.get('status') == 'success' else 'bad'}'>"
        f"{e(str(ep.get('status', 'unknown')))}</span></h2>",
        f"<p>{e(str(ep.get('reason', 'the recording holds no episode status')))}</p>",
        f"<p>sim time {ep.get('elapsed_s', 0):.1f} s, path {ep.get('path_length_m', 0):.2f} m, collisions "
        f"{ep.get('collisions', 0)}, distance to goal {_fmt(ep.get('distance_to_goal_m'))} m, "
        f"{len(d.decisions)} decisions ({sum(1 for x in d.decisions if x.get('fallback'))} fallbacks, "
        f"{sum(1 for x in d.decisions if x.get('guard_reason'))} held by the collision guard)</p>",
        "<h2>Trajectory</h2><img src='trajectory.png'>",
        "<h2>First-person view at decision points (raw above, enhanced below"
        + (", the sonar fan the executor was shown at the bottom" if d.sonar_images else "")
        + ")</h2><img src='frames.png' width='100%'>",
        "<ol type='A'>"
        + "".join(f"<li>step {c['step']}: {e(c['reasoning'])}</li>" for c in chosen)
        + "</ol>",
        "<h2>Plan</h2>",
    ]
    if d.plans:
        p = d.plans[-1]
        parts.append(f"<p>from {e(p.get('model', ''))}; ok={p.get('ok')} {e(p.get('refusal', ''))}</p><ol>")
        parts += [
            f"<li>{e(s['instruction'])} <i>(done when: {e(s.get('done_when', ''))})</i></li>"
            for s in p["sub_tasks"]
        ]
        parts.append(
            f"</ol><details><summary>chain-of-thought</summary><pre>{e(p.get('reasoning', ''))}</pre></details>"
        )
    elif d.compact_plans and _compact(d.compact_plans[-1]) is not None:
        # Over a narrow link only the typed plan crossed; the words are the vehicle's rendering, the
        # chain-of-thought the shore's record.
        c = _compact(d.compact_plans[-1])
        assert c is not None
        rendered = plan_from_compact(c, "")
        parts.append(
            f"<p>typed plan over the narrow link ({e(c.status)} {e(c.refusal)}), as the vehicle rendered it:</p><ol>"
        )
        parts += [
            f"<li>{e(s.instruction)} <i>(done when: {e(s.done_when)})</i></li>" for s in rendered.sub_tasks
        ]
        cot = d.shore_plans[-1].get("reasoning", "") if d.shore_plans else "(not in this recording)"
        parts.append(
            f"</ol><details><summary>chain-of-thought (kept on shore)</summary><pre>{e(cot)}</pre></details>"
        )
    else:
        parts.append("<p>No plan was received (single-brain mode, or the link never delivered one).</p>")
    parts.append(
        "<h2>Steps</h2><table><tr><th>step</th><th>sub-task</th><th>decision</th><th>done</th>"
        "<th>latency ms</th><th>reasoning</th></tr>"
    )
    for x in d.decisions:
        flag = " (fallback: " + e(x.get("fallback_reason", "")) + ")" if x.get("fallback") else ""
        flag += " (collision guard: " + e(x.get("guard_reason", "")) + ")" if x.get("guard_reason") else ""
        parts.append(
            f"<tr><td>{x['step']}</td><td>{x['sub_task_index']}: {e(x['sub_task'])}</td>"
            f"<td>{x['decision']} {x['velocity']}{flag}</td><td>{'sub-task ' if x['sub_task_done'] else ''}"
            f"{'mission' if x['mission_done'] else ''}</td><td>{x['latency_ms']:.0f}</td>"
            f"<td>{e(x['reasoning'])}</td></tr>"
        )
    parts.append("</table><h2>Velocity against the reference</h2><img src='velocity.png' width='100%'>")
    parts.append("<h2>Link events</h2><ul>")
    for stamp, req in d.plan_requests:
        parts.append(f"<li>t={stamp / 1e9:.1f} s plan request {req['request_id']} ({e(req['reason'])})</li>")
    for ls in d.link:
        parts.append(
            f"<li>t={ls['stamp_ns'] / 1e9:.1f} s link {e(ls['profile'])}, surfaced={ls['surfaced']}, "
            f"delivered {ls['delivered_total']}, dropped {ls['dropped_total']}</li>"
        )
    parts.append("</ul>")
    html_path = out_dir / "report.html"
    html_path.write_text("\n".join(parts))
    (out_dir / "summary.json").write_text(
        json.dumps({"episode": ep, "decisions": len(d.decisions)}, indent=2)
    )
    return html_path


def _compact(data: dict[str, Any]) -> PlanCompact | None:
    try:
        return from_plain(PlanCompact, data)
    except DecodeError:  # a recording of another version: the report goes on without it
        return None


def _fmt(v: Any) -> str:
    return "n/a" if v is None else f"{float(v):.2f}"
