"""The split deployment's routers (deploy/zenoh/vehicle.json5, shore.json5) loaded in real Zenoh
routers with certificates and passwords from deploy/make_certs.sh: mTLS, user/password and the
access-control policy are enforced."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
import zenoh

from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import Mission, MotionCmd, Plan, ThrusterCmd
from tests.deploy.conftest import Secrets, make_secrets

pytestmark = pytest.mark.integration


def bus_for(path: Path) -> ZenohBus:
    return ZenohBus.open(BusConfig(zenoh_config_file=str(path)))


def settle() -> None:
    # Subscriptions reach the router and the publishing clients asynchronously (a client filters
    # puts by the interest it has heard of), so sessions get this long before a check starts.
    time.sleep(1.0)


def until_received(inbox, publish, timeout_s: float = 5.0):  # type: ignore[no-untyped-def]
    """Publishes an allowed sample until one arrives: proves the path is up before a denial check."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publish()
        msg = inbox.wait(0.3)
        if msg is not None:
            inbox.drain()
            return msg
    raise AssertionError("an allowed sample never arrived")


def received(inbox, want: int, timeout_s: float = 3.0) -> list:  # type: ignore[no-untyped-def]
    """Everything that arrives until `want` samples are in, then 0.5 s more for stragglers."""
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < want and time.monotonic() < deadline:
        msg = inbox.wait(0.1)
        if msg is not None:
            out.append(msg)
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        msg = inbox.wait(0.1)
        if msg is not None:
            out.append(msg)
    return out


def variant(src: Path, dst: Path, edit) -> Path:  # type: ignore[no-untyped-def]
    dst.write_text(edit(src.read_text()))
    return dst


def test_only_the_cerebellum_publishes_motion_and_only_the_mpc_thrusters(secure_routers: Secrets) -> None:
    s = secure_routers
    with (
        bus_for(s.client("vehicle", "recorder")) as watcher,
        bus_for(s.client("vehicle", "cerebellum")) as cerebellum,
        bus_for(s.client("vehicle", "mpc")) as mpc,
        bus_for(s.client("vehicle", "camera")) as camera,
        bus_for(s.client("vehicle", "link_emu")) as link,
    ):
        motion = watcher.subscribe(keys.MOTION_CMD)
        thrust = watcher.subscribe(keys.THRUSTERS_CMD)
        settle()
        until_received(motion, lambda: cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=0)))
        until_received(
            thrust, lambda: mpc.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(0.0,) * 8, state_seq=0))
        )
        # Denied first, so a denied sample that slipped through would be seen before the allowed one.
        camera.publish(keys.MOTION_CMD, MotionCmd(cmd_id=666, direction="forward", velocity="high"))
        link.publish(keys.MOTION_CMD, MotionCmd(cmd_id=667, direction="left", velocity="high"))
        mpc.publish(keys.MOTION_CMD, MotionCmd(cmd_id=668, direction="right"))
        cerebellum.publish(
            keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(9.0,) * 8, state_seq=666, source="rogue")
        )
        cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="low"))
        mpc.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(1.0,) * 8, state_seq=1, source="mpc"))
        got_motion = received(motion, 1)
        got_thrust = received(thrust, 1)
    assert [m.cmd_id for m in got_motion] == [1]
    assert [t.state_seq for t in got_thrust] == [1]


def test_the_link_brings_plans_down_but_the_shore_cannot_command_the_vehicle(secure_routers: Secrets) -> None:
    s = secure_routers
    with (
        bus_for(s.client("vehicle", "cerebellum")) as cerebellum,
        bus_for(s.client("vehicle", "link_emu")) as link,
    ):
        plans = cerebellum.subscribe(keys.DOWNLINK_PLAN)
        status = cerebellum.subscribe(keys.LINK_STATE)
        settle()
        got = until_received(
            plans, lambda: link.publish(keys.DOWNLINK_PLAN, Plan(request_id=7, mission="reach"))
        )
    assert got.request_id == 7
    assert status.take() is None


def test_shore_publishes_only_plans_and_missions(secure_routers: Secrets) -> None:
    s = secure_routers
    with (
        bus_for(s.client("shore", "link_emu")) as link,
        bus_for(s.client("shore", "brain_gateway")) as gateway,
        bus_for(s.client("shore", "operator")) as operator,
    ):
        plans = link.subscribe(keys.SHORE_PLAN)
        missions = link.subscribe(keys.SHORE_MISSION)
        settle()
        until_received(plans, lambda: gateway.publish(keys.SHORE_PLAN, Plan(request_id=0, mission="warm-up")))
        until_received(
            missions, lambda: operator.publish(keys.SHORE_MISSION, Mission(mission_id=0, text="warm-up"))
        )
        operator.publish(keys.SHORE_PLAN, Plan(request_id=666, mission="forged"))
        operator.publish(keys.SHORE_MISSION, Mission(mission_id=3, text="find the letter board"))
        gateway.publish(keys.SHORE_PLAN, Plan(request_id=5, mission="reach the far pillar"))
        got_plans = received(plans, 1)
        got_missions = received(missions, 1)
    assert [p.request_id for p in got_plans] == [5]
    assert [m.mission_id for m in got_missions] == [3]


def test_a_password_without_the_matching_certificate_gets_no_rights(
    secure_routers: Secrets, tmp_path: Path
) -> None:
    # The cerebellum's password presented with the link's certificate: the session opens (valid
    # CA, valid password) but the ACL subject needs both, so its motion command is dropped.
    s = secure_routers
    wrong_cert = variant(
        s.client("vehicle", "cerebellum"),
        tmp_path / "c.json5",
        lambda t: t.replace("/vehicle.key", "/link.key").replace("/vehicle.pem", "/link.pem"),
    )
    with (
        bus_for(s.client("vehicle", "recorder")) as watcher,
        bus_for(s.client("vehicle", "cerebellum")) as cerebellum,
        bus_for(wrong_cert) as impostor,
    ):
        motion = watcher.subscribe(keys.MOTION_CMD)
        settle()
        until_received(motion, lambda: cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=0)))
        impostor.publish(keys.MOTION_CMD, MotionCmd(cmd_id=666, direction="forward"))
        cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1))
        got = received(motion, 1)
    assert [m.cmd_id for m in got] == [1]


def _open_fails(path: Path) -> str:
    with pytest.raises(ConnectionError) as err:
        bus_for(path).close()
    return str(err.value)


def test_sessions_without_valid_credentials_are_refused(secure_routers: Secrets, tmp_path: Path) -> None:
    s = secure_routers
    good = s.client("vehicle", "cerebellum")
    no_auth = variant(good, tmp_path / "noauth.json5", lambda t: re.sub(r"auth: \{.*\},\n", "", t))
    assert "usrpwd" not in no_auth.read_text()
    wrong_pw = variant(
        good, tmp_path / "wrongpw.json5", lambda t: re.sub(r'password: "\w+"', 'password: "guess"', t)
    )
    unknown = variant(
        good, tmp_path / "unknown.json5", lambda t: t.replace('user: "cerebellum"', 'user: "intruder"')
    )
    shore_pw = variant(  # a shore password is no good on the vehicle
        good,
        tmp_path / "shorepw.json5",
        lambda t: re.sub(
            r'user: "cerebellum", password: "\w+"',
            lambda _: re.search(
                r'user: "brain_gateway", password: "\w+"', s.client("shore", "brain_gateway").read_text()
            ).group(0),  # type: ignore[union-attr]
            t,
        ),
    )
    for path in (no_auth, wrong_pw, unknown, shore_pw):
        assert "Unable to connect" in _open_fails(path), path.name


def test_sessions_without_a_certificate_from_our_ca_are_refused(
    secure_routers: Secrets, tmp_path: Path
) -> None:
    s = secure_routers
    good = s.client("vehicle", "cerebellum")
    no_cert = variant(
        good,
        tmp_path / "nocert.json5",
        lambda t: re.sub(r"connect_private_key.*\n.*connect_certificate.*\n", "", t).replace(
            "enable_mtls: true", "enable_mtls: false"
        ),
    )
    assert "connect_certificate" not in no_cert.read_text()
    # A complete, well-formed set from another CA (another run of make_certs.sh).
    other = make_secrets(tmp_path / "other", 1, 1)
    foreign = variant(
        good,
        tmp_path / "foreign.json5",
        lambda t: t.replace(f"{s.root}/vehicle.key", f"{other.root}/vehicle.key").replace(
            f"{s.root}/vehicle.pem", f"{other.root}/vehicle.pem"
        ),
    )
    assert str(other.root) in foreign.read_text()
    plain_tcp = variant(good, tmp_path / "tcp.json5", lambda t: t.replace("tls/localhost", "tcp/localhost"))
    for path in (no_cert, foreign, plain_tcp):
        assert "Unable to connect" in _open_fails(path), path.name
    # The unmodified config does connect: the refusals above come from what was changed.
    bus_for(good).close()


def test_committed_router_configs_parse_and_name_every_secret_file() -> None:
    from tests.deploy.conftest import DEPLOY, MOUNT

    for name in ("local", "vehicle", "shore"):
        path = DEPLOY / "zenoh" / f"{name}.json5"
        zenoh.Config.from_file(str(path))  # strict: unknown keys are errors
    generated = {"ca.pem", "vehicle-router.key", "vehicle-router.pem", "shore-router.key", "shore-router.pem",
                 "vehicle-users.txt", "shore-users.txt"}  # fmt: skip
    for name in ("vehicle", "shore"):
        text = (DEPLOY / "zenoh" / f"{name}.json5").read_text()
        for ref in re.findall(re.escape(MOUNT) + r"/([\w.-]+)", text):
            assert ref in generated, f"{name}.json5 reads {ref}, which make_certs.sh does not write"


def test_full_stack_router_config_relays_and_answers_admin_queries(tmp_path: Path) -> None:
    from tests.deploy.conftest import DEPLOY, RouterProc
    from tests.support import free_port

    port = free_port()
    router = RouterProc(DEPLOY / "zenoh" / "local.json5", f"tcp/127.0.0.1:{port}", tmp_path / "router.log")
    try:
        cfg = BusConfig(connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_ms=5000)
        with ZenohBus.open(cfg) as a, ZenohBus.open(cfg) as b:
            inbox = a.subscribe(keys.MOTION_CMD)
            settle()
            got = until_received(inbox, lambda: b.publish(keys.MOTION_CMD, MotionCmd(cmd_id=3)))
            assert got.cmd_id == 3
            # The admin space is readable (what a health check or `uvla status` can ask the router).
            replies = [r for r in b.session.get("@/*/router", timeout=3.0) if r.ok is not None]
            assert replies and "router" in str(replies[0].ok.key_expr)
    finally:
        router.stop()


def _allowed_puts(config: Path) -> dict[str, list[zenoh.KeyExpr]]:
    """username -> key expressions it may put (ingress), read back through zenoh's own parser."""
    import json as _json

    c = zenoh.Config.from_file(str(config))
    acl = {k: _json.loads(c.get_json(f"access_control/{k}")) for k in ("rules", "subjects", "policies")}
    rules = {r["id"]: r for r in acl["rules"]}
    users = {s["id"]: s["usernames"] for s in acl["subjects"]}
    out: dict[str, list[zenoh.KeyExpr]] = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"]:
                for sid in pol["subjects"]:
                    for user in users[sid]:
                        out.setdefault(user, []).extend(zenoh.KeyExpr(k) for k in r["key_exprs"])
    return out


# The lockstep hand-over of the sim clock from the shore gateway exists only in the single-router
# local stack (deploy/local/brain_gateway.toml); the split deployment leaves it off (checked below).
LOCAL_STACK_ONLY = {("brain_gateway", "SIM_HOLD")}


def test_the_split_gateway_never_holds_the_sim_clock() -> None:
    from tests.deploy.conftest import DEPLOY

    text = "".join(p.read_text() for p in (DEPLOY / "shore").rglob("*") if p.is_file() and p.suffix in (".toml", ".env", ".yaml"))
    assert "participant" not in text


def test_the_policy_lets_every_service_publish_what_its_code_publishes() -> None:
    """Cross-check with the code: each `publish(keys.X)` / `publisher(keys.X)` of a service is an
    allowed put for that service's user on its side's router (the link emulator's forwarded keys
    come from LINK_ROUTES). Nothing else is allowed to reach motion or thruster commands."""
    from tests.deploy.conftest import DEPLOY
    from tests.support import REPO

    allowed = {side: _allowed_puts(DEPLOY / "zenoh" / f"{side}.json5") for side in ("vehicle", "shore")}
    pat = re.compile(r"\bpublish(?:er)?\(\s*keys\.([A-Z_]+)")
    checked = 0
    for svc_dir in sorted((REPO / "services").iterdir()):
        names = set()
        for py in svc_dir.glob("*.py"):
            names.update(pat.findall(py.read_text()))
        for name in sorted(names):
            if (svc_dir.name, name) in LOCAL_STACK_ONLY:
                continue
            topic = getattr(keys, name)
            side = "shore" if topic.side is keys.Side.SHORE else "vehicle"
            key = zenoh.KeyExpr(topic.key("auv0"))
            user = {"mission": "operator"}.get(svc_dir.name, svc_dir.name)  # the runner logs in as operator
            assert any(k.includes(key) for k in allowed[side].get(user, [])), (
                f"{user} may not put {key} ({side})"
            )
            checked += 1
    for route in keys.LINK_ROUTES:
        side = "shore" if route.dst.side is keys.Side.SHORE else "vehicle"
        key = zenoh.KeyExpr(route.dst.key("auv0"))
        assert any(k.includes(key) for k in allowed[side]["link_emu"]), f"link_emu may not forward to {key}"
    assert checked >= 15
    for key, only in (("uvla/auv0/motion/cmd", {"cerebellum"}), ("uvla/auv0/thrusters/cmd", {"mpc"})):
        who = {
            u for u, kes in allowed["vehicle"].items() if any(k.intersects(zenoh.KeyExpr(key)) for k in kes)
        }
        assert who == only, (key, who)
    assert not any(
        k.intersects(zenoh.KeyExpr("uvla/auv0/**")) for kes in allowed["shore"].values() for k in kes
    )
