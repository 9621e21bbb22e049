"""The split deployment's routers (deploy/zenoh/vehicle.json5, shore.json5) loaded in real Zenoh
routers with the per-identity bundles of deploy/make_certs.sh: mTLS, the identity in each
certificate and the access-control policy are enforced. Each identity's own credentials are tried
on every key it does not own, and on every other identity's health token.

Denials are proven without waiting on the clock where the protocol allows it: a session's samples
of one priority reach a subscriber in order, so when the allowed sample a session sent last has
arrived, a denied sample it sent before would have arrived too."""

from __future__ import annotations

import re
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh

from shared import keys
from shared.bus import Inbox, ZenohBus
from shared.config import BusConfig
from shared.messages import Mission, MotionCmd, Plan, ThrusterCmd
from tests.deploy.conftest import DEPLOY, MOUNT, Secrets, make_secrets

pytestmark = pytest.mark.integration

VEHICLE_IDS = (
    "sim",
    "camera",
    "enhance",
    "mpc",
    "cerebellum",
    "heuristic_vlm",
    "link_emu",
    "recorder",
    "diag",
    "operator",
    "sonar",
)
SHORE_IDS = ("brain_gateway", "heuristic_vlm", "link_emu", "recorder", "operator")
DEADLINE_S = 20.0
# Tokens: a service declares the health token of its own name; tools (operator) declare none.
TOKEN_OF = {i: i for i in (*VEHICLE_IDS, *SHORE_IDS) if i != "operator"}
# The lockstep hand-over of the sim clock from the shore gateway exists only in the single-router
# local stack (deploy/local/brain_gateway.toml); the split deployment leaves it off (checked below).
LOCAL_STACK_ONLY = {("brain_gateway", "SIM_HOLD")}


def bus_for(path: Path) -> ZenohBus:
    return ZenohBus.open(BusConfig(zenoh_config_file=str(path)))


def wait_until(cond: Callable[[], bool], what: str, timeout_s: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"{what} within {timeout_s:.0f} s")
        time.sleep(0.05)


def until_received(
    inbox: Inbox[Any], publish: Callable[[], None], primed: Callable[[Any], bool]
) -> list[Any]:
    """Publishes an allowed priming sample until one arrives: the path is up before a check starts.
    `primed` tells priming samples apart (more of them may still arrive later, and are ignored);
    what else arrived meanwhile is returned."""
    others: list[Any] = []
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        publish()
        end = time.monotonic() + 0.3
        while (msg := inbox.wait(max(0.0, end - time.monotonic()))) is not None:
            if primed(msg):
                return others
            others.append(msg)
    raise AssertionError(f"an allowed sample never arrived (got {others})")


def received_until(
    inbox: Inbox[Any], last: Callable[[Any], bool], primed: Callable[[Any], bool]
) -> list[Any]:
    """Everything but priming samples, up to and including the one `last` recognises."""
    out: list[Any] = []
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        msg = inbox.wait(0.1)
        if msg is None or primed(msg):
            continue
        out.append(msg)
        if last(msg):
            return out
    raise AssertionError(f"the allowed sample never arrived (got {out})")


def variant(src: Path, dst: Path, edit: Callable[[str], str]) -> Path:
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
        assert not until_received(
            motion, lambda: cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=0)), lambda m: m.cmd_id == 0
        )
        assert not until_received(
            thrust,
            lambda: mpc.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(0.0,) * 8, state_seq=0)),
            lambda t: t.state_seq == 0,
        )
        # Denied first: those from the sessions that also send the allowed sample are then seen
        # before it if they slip through; the others have had all that time to arrive.
        camera.publish(keys.MOTION_CMD, MotionCmd(cmd_id=666, direction="forward", velocity="high"))
        link.publish(keys.MOTION_CMD, MotionCmd(cmd_id=667, direction="left", velocity="high"))
        mpc.publish(keys.MOTION_CMD, MotionCmd(cmd_id=668, direction="right"))
        cerebellum.publish(
            keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(9.0,) * 8, state_seq=666, source="rogue")
        )
        camera.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(9.0,) * 8, state_seq=667, source="rogue"))
        cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="low"))
        mpc.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=(1.0,) * 8, state_seq=1, source="mpc"))
        got_motion = received_until(motion, lambda m: m.cmd_id == 1, lambda m: m.cmd_id == 0)
        got_thrust = received_until(thrust, lambda t: t.state_seq == 1, lambda t: t.state_seq == 0)
        got_motion += [m for m in motion.drain() if m.cmd_id != 0]
        got_thrust += [t for t in thrust.drain() if t.state_seq != 0]
    assert [m.cmd_id for m in got_motion] == [1]
    assert [t.state_seq for t in got_thrust] == [1]


def test_the_link_brings_plans_down_but_the_shore_cannot_command_the_vehicle(secure_routers: Secrets) -> None:
    s = secure_routers
    with (
        bus_for(s.client("vehicle", "cerebellum")) as cerebellum,
        bus_for(s.client("vehicle", "link_emu")) as link,
    ):
        plans = cerebellum.subscribe(keys.DOWNLINK_PLAN)
        until_received(
            plans,
            lambda: link.publish(keys.DOWNLINK_PLAN, Plan(request_id=7, mission="reach")),
            lambda p: p.request_id == 7,
        )
    # A shore identity, from our CA and all, is nobody on the vehicle's router.
    shore_cert = variant(
        s.client("vehicle", "operator"),
        s.root / "shore-on-vehicle.json5",
        lambda t: t.replace("/vehicle/operator/cert.", "/shore/operator/cert."),
    )
    with (
        bus_for(s.client("vehicle", "recorder")) as watcher,
        bus_for(shore_cert) as intruder,
        bus_for(s.client("vehicle", "operator")) as operator,
    ):
        missions = watcher.subscribe(keys.MISSION)

        def forge_then_send() -> None:
            intruder.publish(keys.MISSION, Mission(mission_id=666, text="forged"))
            operator.publish(keys.MISSION, Mission(mission_id=1, text="ok"))

        forged = until_received(missions, forge_then_send, lambda m: m.mission_id == 1)
        forged += [m for m in missions.drain() if m.mission_id != 1]
    assert not forged


def test_shore_gateway_publishes_plans_and_only_the_operator_missions(secure_routers: Secrets) -> None:
    s = secure_routers
    with (
        bus_for(s.client("shore", "link_emu")) as link,
        bus_for(s.client("shore", "brain_gateway")) as gateway,
        bus_for(s.client("shore", "operator")) as operator,
    ):
        plans = link.subscribe(keys.SHORE_PLAN)
        missions = link.subscribe(keys.SHORE_MISSION)
        until_received(
            plans,
            lambda: gateway.publish(keys.SHORE_PLAN, Plan(request_id=0, mission="warm-up")),
            lambda p: p.request_id == 0,
        )
        until_received(
            missions,
            lambda: operator.publish(keys.SHORE_MISSION, Mission(mission_id=0, text="warm-up")),
            lambda m: m.mission_id == 0,
        )
        gateway.publish(keys.SHORE_MISSION, Mission(mission_id=666, text="from the cloud API's side"))
        operator.publish(keys.SHORE_PLAN, Plan(request_id=666, mission="forged"))
        operator.publish(keys.SHORE_MISSION, Mission(mission_id=3, text="find the letter board"))
        gateway.publish(keys.SHORE_PLAN, Plan(request_id=5, mission="reach the far pillar"))
        gateway.publish(keys.SHORE_PLAN, Plan(request_id=6, mission="fence"))
        got_plans = received_until(plans, lambda p: p.request_id == 6, lambda p: p.request_id == 0)
        got_missions = received_until(missions, lambda m: m.mission_id == 3, lambda m: m.mission_id == 0)
        # Both fences are in: whatever either session sent before them has arrived too.
        got_plans += [p for p in plans.drain() if p.request_id != 0]
        got_missions += [m for m in missions.drain() if m.mission_id != 0]
    assert [p.request_id for p in got_plans] == [5, 6]
    assert [m.mission_id for m in got_missions] == [3]


def expected_puts() -> dict[str, dict[str, set[str]]]:
    """side -> identity -> keys (vehicle auv0) it publishes, read from the code, not the policy:
    each `publish(keys.X)` / `publisher(keys.X)` of a service; the link emulator's forwarded keys
    (LINK_ROUTES); the operator's tools (`uvla mission`, `uvla ping`)."""
    from tests.support import REPO

    pat = re.compile(r"\bpublish(?:er)?\(\s*keys\.([A-Z_]+)")
    out: dict[str, dict[str, set[str]]] = {"vehicle": {}, "shore": {}}
    sources = {d.name: list(d.glob("*.py")) for d in (REPO / "services").iterdir() if d.is_dir()}
    sources["operator"] = [*sources.pop("mission"), REPO / "services" / "cli.py"]
    for owner, files in sources.items():
        for name in sorted({n for f in files for n in pat.findall(f.read_text())}):
            if (owner, name) in LOCAL_STACK_ONLY:
                continue
            topic = getattr(keys, name)
            side = "shore" if topic.side is keys.Side.SHORE else "vehicle"
            out[side].setdefault(owner, set()).add(topic.key("auv0"))
    for route in keys.LINK_ROUTES:
        side = "shore" if route.dst.side is keys.Side.SHORE else "vehicle"
        out[side].setdefault("link_emu", set()).add(route.dst.key("auv0"))
    # A person on shore sends the vehicle its mission (any Zenoh client with the operator's bundle;
    # the gateway, which talks to an outside API, may not).
    out["shore"].setdefault("operator", set()).add(keys.SHORE_MISSION.key("auv0"))
    return out


def all_keys(side: str) -> list[str]:
    want = keys.Side.SHORE if side == "shore" else keys.Side.VEHICLE
    return sorted(t.key("auv0") for t in keys.ALL_TOPICS if t.side is want)


@pytest.mark.parametrize("side", ["vehicle", "shore"])
def test_each_identity_is_refused_every_key_it_does_not_own(secure_routers: Secrets, side: str) -> None:
    s = secure_routers
    ids = VEHICLE_IDS if side == "vehicle" else SHORE_IDS
    owns = expected_puts()[side]
    assert owns.get("mpc" if side == "vehicle" else "brain_gateway"), owns
    every = all_keys(side)
    got: list[tuple[str, str]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.append((sample.payload.to_bytes().decode(), str(sample.key_expr)))

    sessions: dict[str, ZenohBus] = {}
    try:
        watcher = bus_for(s.client(side, "recorder"))  # a session of its own: puts never loop back locally
        sessions["@watcher"] = watcher
        sub = watcher.session.declare_subscriber("uvla/shore/**" if side == "shore" else "uvla/**", on_sample)
        pubs: dict[str, dict[str, zenoh.Publisher]] = {}
        for ident in ids:
            sessions[ident] = bus = bus_for(s.client(side, ident))
            # One priority and congestion control for every key: the session's samples stay in order.
            pubs[ident] = {
                k: bus.session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                for k in every
            }
        # A publisher sends nothing until it knows of a subscriber: wait until each knows the watcher.
        wait_until(
            lambda: all(p.matching_status.matching for ps in pubs.values() for p in ps.values()),
            "every publisher did not see the watcher's subscription",
        )
        allowed = {i: owns.get(i, set()) for i in ids}
        # Identities that own no key first: their samples get the most time to show up.
        for ident in sorted(ids, key=lambda i: bool(allowed[i])):
            denied = [k for k in every if k not in allowed[ident]]
            for k in [*denied, *sorted(allowed[ident])]:  # denied first, then the allowed ones as a fence
                pubs[ident][k].put(ident.encode())
        want = {(i, k) for i in ids for k in allowed[i]}
        wait_until(lambda: want <= set(got), f"allowed samples missing: {sorted(want - set(got))}")
        sub.undeclare()
    finally:
        for bus in sessions.values():
            bus.close()
    leaked = sorted(set(got) - want)
    assert not leaked, f"{side}: samples delivered from identities that do not own the key: {leaked}"


@pytest.mark.parametrize("side", ["vehicle", "shore"])
def test_health_tokens_are_per_identity(secure_routers: Secrets, side: str) -> None:
    s = secure_routers
    ids = [i for i in (VEHICLE_IDS if side == "vehicle" else SHORE_IDS) if i in TOKEN_OF]
    seen: set[str] = set()
    lock = threading.Lock()

    def on_token(key: str, alive: bool) -> None:
        if alive:
            with lock:
                seen.add(keys.parse_health_key(key)[1])

    sessions = []
    try:
        watcher = bus_for(s.client(side, "operator"))
        sessions.append(watcher)
        watcher.on_liveliness(keys.health_wildcard(), on_token)
        for ident in ids:
            bus = bus_for(s.client(side, ident))
            sessions.append(bus)
            for other in ids:
                if other != ident:
                    bus.declare_token(other)  # another service's token: refused
            bus.declare_token("impostor")  # a name nobody runs
            bus.declare_token(ident)  # its own, declared last: the fence
        wait_until(lambda: set(ids) <= seen, f"own tokens missing: {set(ids) - seen}")
    finally:
        for bus in sessions:
            bus.close()
    assert seen == set(ids), f"tokens declared by identities that are not the service: {seen - set(ids)}"


def test_a_certificate_from_our_ca_that_names_no_identity_gets_no_rights(
    secure_routers: Secrets, tmp_path: Path
) -> None:
    # Minted with the CA key (which only the certificate machine holds): valid, but nobody.
    s = secure_routers
    ca = s.root / "ca"
    key, csr, pem, ext = tmp_path / "x.key", tmp_path / "x.csr", tmp_path / "x.pem", tmp_path / "x.ext"
    ext.write_text(
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=clientAuth\n"
    )
    subprocess.run(
        [
            "openssl",
            "req",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            str(key),
            "-out",
            str(csr),
            "-subj",
            "/CN=vehicle.intruder",
        ],
        check=True,
        capture_output=True,
    )
    subprocess.run(
        [
            "openssl",
            "x509",
            "-req",
            "-in",
            str(csr),
            "-CA",
            str(ca / "ca.pem"),
            "-CAkey",
            str(ca / "ca.key"),
            "-CAserial",
            str(tmp_path / "x.srl"),
            "-CAcreateserial",
            "-out",
            str(pem),
            "-days",
            "1",
            "-extfile",
            str(ext),
        ],
        check=True,
        capture_output=True,
    )
    nobody = variant(
        s.client("vehicle", "cerebellum"),
        tmp_path / "nobody.json5",
        lambda t: t.replace(str(s.bundle("vehicle", "cerebellum") / "cert.key"), str(key)).replace(
            str(s.bundle("vehicle", "cerebellum") / "cert.pem"), str(pem)
        ),
    )
    with (
        bus_for(s.client("vehicle", "recorder")) as watcher,
        bus_for(s.client("vehicle", "cerebellum")) as cerebellum,
        bus_for(nobody) as intruder,
    ):
        motion = watcher.subscribe(keys.MOTION_CMD)
        spy = intruder.subscribe(keys.MOTION_CMD)  # it may not even read

        def forge_then_send() -> None:
            intruder.publish(keys.MOTION_CMD, MotionCmd(cmd_id=666, direction="forward"))
            cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1))

        forged = until_received(motion, forge_then_send, lambda m: m.cmd_id == 1)
        forged += [m for m in motion.drain() if m.cmd_id != 1]
        # What it reads is only its own samples (delivered inside its session; the priming loop may
        # have sent the forgery more than once), nothing the router sent.
        assert {m.cmd_id for m in spy.drain()} <= {666}
    assert not forged


def _open_fails(path: Path) -> str:
    with pytest.raises(ConnectionError) as err:
        bus_for(path).close()
    return str(err.value)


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
    # A complete, well-formed bundle from another CA (another run of make_certs.sh).
    other = make_secrets(tmp_path / "other", 1, 1)
    mine, theirs = s.bundle("vehicle", "cerebellum"), other.bundle("vehicle", "cerebellum")
    foreign = variant(
        good, tmp_path / "foreign.json5", lambda t: t.replace(f"{mine}/cert.", f"{theirs}/cert.")
    )
    assert str(theirs) in foreign.read_text()
    plain_tcp = variant(good, tmp_path / "tcp.json5", lambda t: t.replace("tls/localhost", "tcp/localhost"))
    for path in (no_cert, foreign, plain_tcp):
        assert "Unable to connect" in _open_fails(path), path.name
    # The unmodified config does connect: the refusals above come from what was changed.
    bus_for(good).close()


def test_committed_router_configs_parse_and_read_only_their_own_bundle() -> None:
    for name in ("local", "vehicle", "shore"):
        zenoh.Config.from_file(str(DEPLOY / "zenoh" / f"{name}.json5"))  # strict: unknown keys are errors
    for side in ("vehicle", "shore"):
        text = (DEPLOY / "zenoh" / f"{side}.json5").read_text()
        refs = set(re.findall('"' + re.escape(MOUNT) + r'/([^"]+)"', text))
        assert refs == {f"{side}/router/ca.pem", f"{side}/router/router.key", f"{side}/router/router.pem"}, (
            refs
        )
        assert "dictionary_file" not in text and "usrpwd" not in text


def test_full_stack_router_config_relays_and_answers_admin_queries(tmp_path: Path) -> None:
    from tests.deploy.conftest import RouterProc
    from tests.support import free_port

    port = free_port()
    router = RouterProc(DEPLOY / "zenoh" / "local.json5", f"tcp/127.0.0.1:{port}", tmp_path / "router.log")
    try:
        cfg = BusConfig(connect=(f"tcp/127.0.0.1:{port}",), connect_timeout_ms=5000)
        with ZenohBus.open(cfg) as a, ZenohBus.open(cfg) as b:
            inbox = a.subscribe(keys.MOTION_CMD)
            until_received(
                inbox, lambda: b.publish(keys.MOTION_CMD, MotionCmd(cmd_id=3)), lambda m: m.cmd_id == 3
            )
            # The admin space is readable (what a health check or `uvla status` can ask the router).
            replies = [r for r in b.session.get("@/*/router", timeout=3.0) if r.ok is not None]
            assert replies and "router" in str(replies[0].ok.key_expr)
    finally:
        router.stop()


def _allowed_puts(config: Path) -> dict[str, list[zenoh.KeyExpr]]:
    """identity -> key expressions it may put (ingress), read back through zenoh's own parser."""
    import json as _json

    c = zenoh.Config.from_file(str(config))
    acl = {k: _json.loads(c.get_json(f"access_control/{k}")) for k in ("rules", "subjects", "policies")}
    rules = {r["id"]: r for r in acl["rules"]}
    names = {sub["id"]: [cn.split(".", 1)[1] for cn in sub["cert_common_names"]] for sub in acl["subjects"]}
    out: dict[str, list[zenoh.KeyExpr]] = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"]:
                for sid in pol["subjects"]:
                    for ident in names[sid]:
                        out.setdefault(ident, []).extend(zenoh.KeyExpr(k) for k in r["key_exprs"])
    return out


def test_the_split_gateway_never_holds_the_sim_clock() -> None:
    text = "".join(
        p.read_text()
        for p in (DEPLOY / "shore").rglob("*")
        if p.is_file() and p.suffix in (".toml", ".env", ".yaml")
    )
    assert "participant" not in text


def test_the_policy_lets_every_service_publish_what_its_code_publishes() -> None:
    """Cross-check with the code, without a router: each key a service's code publishes is an
    allowed put for that identity on its side's router; nothing else reaches motion or thrust."""
    allowed = {side: _allowed_puts(DEPLOY / "zenoh" / f"{side}.json5") for side in ("vehicle", "shore")}
    checked = 0
    for side, owners in expected_puts().items():
        for ident, ks in owners.items():
            for key in ks:
                assert any(k.includes(zenoh.KeyExpr(key)) for k in allowed[side].get(ident, [])), (
                    f"{ident} may not put {key} ({side})"
                )
                checked += 1
    assert checked >= 15
    for key, only in (("uvla/auv0/motion/cmd", {"cerebellum"}), ("uvla/auv0/thrusters/cmd", {"mpc"})):
        who = {
            u for u, kes in allowed["vehicle"].items() if any(k.intersects(zenoh.KeyExpr(key)) for k in kes)
        }
        assert who == only, (key, who)
    assert not any(
        k.intersects(zenoh.KeyExpr("uvla/auv0/**")) for kes in allowed["shore"].values() for k in kes
    )
