"""A fleet's access control with real routers and the certificates of deploy/make_certs.sh: one
vehicle's credentials cannot publish (or read) another vehicle's keys.

The shore router of a fleet (deploy/zenoh/fleet/shore.json5) gives each vehicle's link emulator its
own identity (`shore.link_emu.<v>`): it may publish that vehicle's uplink, read that vehicle's shore
keys and declare that vehicle's health token, nothing of another vehicle's. Each vehicle's own router
(deploy/zenoh/fleet/vehicle-<v>.json5) allows that vehicle's key space and identities only. The
committed configs are deploy/zenoh/build_fleet.py's output for auv0..auv2; the routers here run
them as committed (secrets path aside). Denials are fenced as in test_zenoh_security: the allowed
sample a session sends last arrives after any denied one it sent before would have."""

from __future__ import annotations

import importlib.util
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import pytest
import zenoh

from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import MotionCmd, MotionStatus, Plan, PlanRequest
from tests.deploy.conftest import DEPLOY, RouterProc, Secrets, make_secrets, router_config_for
from tests.deploy.test_zenoh_security import (
    _allowed_puts,
    expected_puts,
    received_until,
    until_received,
    variant,
    wait_until,
)
from tests.support import free_port

pytestmark = pytest.mark.integration

FLEET = ("auv0", "auv1")  # running here; the committed configs are for auv0..auv2
FLEET_DIR = DEPLOY / "zenoh" / "fleet"


def build_fleet() -> ModuleType:
    spec = importlib.util.spec_from_file_location("build_fleet", DEPLOY / "zenoh" / "build_fleet.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class FleetRouters:
    def __init__(self, secrets: Secrets, ports: dict[str, int]) -> None:
        self.secrets = secrets
        self.ports = ports  # "shore" and each vehicle id -> its router's port

    def client(self, side: str, identity: str, vehicle: str) -> Path:
        return self.secrets.client(side, f"{identity}.{vehicle}" if identity else vehicle)

    def bus(self, config: Path, vehicle: str) -> ZenohBus:
        return ZenohBus.open(BusConfig(zenoh_config_file=str(config), vehicle_id=vehicle))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FleetRouters]:
    tmp = tmp_path_factory.mktemp("fleet_acl")
    ports = {"shore": free_port(), **{v: free_port() for v in FLEET}}
    # Each vehicle's clients reach their own vehicle's router: {v} in the endpoint, a port here.
    secrets = make_secrets(
        tmp / "secrets", 1, ports["shore"], vehicles=" ".join(FLEET), vehicle_endpoint="tls/localhost:@{v}@"
    )
    for v in FLEET:
        for cfg in secrets.deployed.glob(f"vehicle/*.{v}/zenoh.json5"):
            cfg.write_text(cfg.read_text().replace(f"@{v}@", str(ports[v])))
    routers = []
    try:
        for name, template in (("shore", "shore"), *((v, f"vehicle-{v}") for v in FLEET)):
            cfg = router_config_for(
                FLEET_DIR / f"{template}.json5", secrets.deployed, tmp / f"{template}.json5"
            )
            routers.append(RouterProc(cfg, f"tls/127.0.0.1:{ports[name]}", tmp / f"{template}.log"))
        yield FleetRouters(secrets, ports)
    finally:
        for r in routers:
            r.stop()


def test_on_shore_a_vehicles_link_publishes_its_own_uplink_only(fleet: FleetRouters) -> None:
    gateway_cfg = fleet.secrets.client("shore", "brain_gateway")
    with (
        fleet.bus(gateway_cfg, "auv0") as gw0,
        fleet.bus(gateway_cfg, "auv1") as gw1,
        fleet.bus(fleet.client("shore", "link_emu", "auv0"), "auv0") as link0,
        fleet.bus(fleet.client("shore", "link_emu", "auv1"), "auv1") as link1,
        fleet.bus(fleet.client("shore", "link_emu", "auv0"), "auv1") as link0_as_auv1,
        fleet.bus(fleet.client("shore", "link_emu", "auv1"), "auv0") as link1_as_auv0,
    ):
        req0, req1 = gw0.subscribe(keys.SHORE_PLAN_REQUEST), gw1.subscribe(keys.SHORE_PLAN_REQUEST)
        until_received(
            req0,
            lambda: link0.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=0, mission="m")),
            lambda r: r.request_id == 0,
        )
        until_received(
            req1,
            lambda: link1.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=0, mission="m")),
            lambda r: r.request_id == 0,
        )
        # One process, two sessions with one identity each: its samples for the other vehicle's key
        # are refused; its own (sent last, same credentials) arrive.
        link0_as_auv1.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=666, mission="forged by auv0"))
        link1_as_auv0.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=667, mission="forged by auv1"))
        link0.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=1, mission="auv0's"))
        link1.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=2, mission="auv1's"))
        got0 = received_until(req0, lambda r: r.request_id == 1, lambda r: r.request_id == 0)
        got1 = received_until(req1, lambda r: r.request_id == 2, lambda r: r.request_id == 0)
        got0 += [r for r in req0.drain() if r.request_id != 0]
        got1 += [r for r in req1.drain() if r.request_id != 0]
    assert [r.request_id for r in got0] == [1], got0
    assert [r.request_id for r in got1] == [2], got1


def test_on_shore_a_vehicles_link_reads_its_own_vehicles_plans_only(fleet: FleetRouters) -> None:
    gateway_cfg = fleet.secrets.client("shore", "brain_gateway")
    with (
        fleet.bus(gateway_cfg, "auv0") as gw0,
        fleet.bus(gateway_cfg, "auv1") as gw1,
        fleet.bus(fleet.client("shore", "link_emu", "auv0"), "auv0") as link0,
        fleet.bus(
            fleet.client("shore", "link_emu", "auv0"), "auv1"
        ) as spy,  # auv0's credentials, auv1's keys
        fleet.bus(fleet.client("shore", "link_emu", "auv1"), "auv1") as link1,
    ):
        mine, theirs, seen = (
            link0.subscribe(keys.SHORE_PLAN),
            spy.subscribe(keys.SHORE_PLAN),
            link1.subscribe(keys.SHORE_PLAN),
        )
        wild: list[str] = []
        lock = threading.Lock()

        got_wild = threading.Event()

        def on_any(sample: zenoh.Sample) -> None:
            with lock:
                wild.append(str(sample.key_expr))
            got_wild.set()

        link0.session.declare_subscriber("uvla/shore/*/downlink/**", on_any)  # a wildcard over the fleet
        until_received(
            mine,
            lambda: gw0.publish(keys.SHORE_PLAN, Plan(request_id=0, mission="m")),
            lambda p: p.request_id == 0,
        )
        # The wildcard is declared apart from `mine` (and its callback runs on its own thread): it may
        # join later. Publish until it has seen its own vehicle's plan too, so an empty set is a failure.
        deadline = time.monotonic() + 30.0
        while not got_wild.wait(0.2):
            assert time.monotonic() < deadline, "the fleet wildcard never received auv0's own plan"
            gw0.publish(keys.SHORE_PLAN, Plan(request_id=0, mission="m"))
        until_received(
            seen,
            lambda: gw1.publish(keys.SHORE_PLAN, Plan(request_id=0, mission="m")),
            lambda p: p.request_id == 0,
        )
        gw1.publish(keys.SHORE_PLAN, Plan(request_id=5, mission="for auv1 only"))
        gw0.publish(keys.SHORE_PLAN, Plan(request_id=6, mission="for auv0"))
        received_until(seen, lambda p: p.request_id == 5, lambda p: p.request_id == 0)
        received_until(mine, lambda p: p.request_id == 6, lambda p: p.request_id == 0)
        leaked = theirs.drain()
        with lock:
            wild_keys = set(wild)
    assert leaked == [], f"auv0's link read auv1's plans: {leaked}"
    assert wild_keys and all("/auv0/" in k for k in wild_keys), wild_keys


def test_on_shore_a_vehicles_link_declares_its_own_health_token_only(fleet: FleetRouters) -> None:
    seen: set[tuple[str, str]] = set()
    lock = threading.Lock()

    def on_token(key: str, alive: bool) -> None:
        if alive:
            with lock:
                seen.add(keys.parse_health_key(key))

    with fleet.bus(fleet.secrets.client("shore", "operator"), "auv0") as watcher:
        watcher.on_liveliness(keys.health_wildcard(), on_token)
        with (
            fleet.bus(fleet.client("shore", "link_emu", "auv0"), "auv1") as forge,
            fleet.bus(fleet.client("shore", "link_emu", "auv0"), "auv0") as own,
        ):
            forge.declare_token("link_emu")  # auv1's link token with auv0's credentials: refused
            forge.declare_token("brain_gateway")
            own.declare_token("link_emu")  # the fence
            wait_until(lambda: ("auv0", "link_emu") in seen, "auv0's own link token")
            with lock:
                got = set(seen)
    assert got == {("auv0", "link_emu")}, got


def test_on_a_vehicles_router_another_vehicles_credentials_are_nobody(fleet: FleetRouters) -> None:
    own_cerebellum = fleet.client("vehicle", "cerebellum", "auv1")
    # auv0's cerebellum bundle (same CA), pointed at auv1's router.
    foreign = variant(
        fleet.client("vehicle", "cerebellum", "auv0"),
        fleet.secrets.root / "auv0-on-auv1.json5",
        lambda t: t.replace(f"localhost:{fleet.ports['auv0']}", f"localhost:{fleet.ports['auv1']}"),
    )
    with (
        fleet.bus(fleet.client("vehicle", "recorder", "auv1"), "auv1") as watcher,
        fleet.bus(fleet.client("vehicle", "recorder", "auv1"), "auv0") as watcher0,
        fleet.bus(own_cerebellum, "auv1") as cerebellum,
        fleet.bus(own_cerebellum, "auv0") as cerebellum_other_keys,
        fleet.bus(foreign, "auv1") as intruder,
    ):
        motion, other = watcher.subscribe(keys.MOTION_CMD), watcher0.subscribe(keys.MOTION_CMD)
        until_received(
            motion, lambda: cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=0)), lambda m: m.cmd_id == 0
        )
        intruder.publish(keys.MOTION_CMD, MotionCmd(cmd_id=666, direction="forward", velocity="high"))
        cerebellum_other_keys.publish(
            keys.MOTION_CMD, MotionCmd(cmd_id=667, direction="left")
        )  # auv0's key, on auv1
        cerebellum.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1))
        got = received_until(motion, lambda m: m.cmd_id == 1, lambda m: m.cmd_id == 0)
        got += [m for m in motion.drain() if m.cmd_id != 0]
        stray = other.drain()
    assert [m.cmd_id for m in got] == [1]
    assert stray == []


def test_each_vehicles_own_credentials_work_on_its_own_router(fleet: FleetRouters) -> None:
    for v in FLEET:
        with (
            fleet.bus(fleet.client("vehicle", "recorder", v), v) as watcher,
            fleet.bus(fleet.client("vehicle", "mpc", v), v) as mpc,
        ):
            status = watcher.subscribe(keys.MOTION_STATUS)
            until_received(
                status,
                lambda mpc=mpc: mpc.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=9)),
                lambda s: s.cmd_id == 9,
            )


def _owns(side: str, vehicle: str) -> dict[str, set[str]]:
    """What each identity's code publishes (tests/deploy/test_zenoh_security), for `vehicle`."""
    return {
        ident: {k.replace("/auv0/", f"/{vehicle}/") for k in ks}
        for ident, ks in expected_puts()[side].items()
    }


def test_the_fleet_policies_give_each_vehicles_identities_exactly_its_keys() -> None:
    vehicles = build_fleet().EXAMPLE
    for v in vehicles:
        allowed = _allowed_puts(FLEET_DIR / f"vehicle-{v}.json5")
        for ident, ks in _owns("vehicle", v).items():
            for key in ks:
                assert any(k.includes(zenoh.KeyExpr(key)) for k in allowed.get(f"{ident}.{v}", [])), (
                    v,
                    ident,
                    key,
                )
        for other in vehicles:
            if other != v:
                probe = zenoh.KeyExpr(f"uvla/{other}/**")
                assert not any(k.intersects(probe) for kes in allowed.values() for k in kes), (v, other)
        assert set(allowed) <= {f"{i}.{v}" for i in _owns("vehicle", v)} | {f"operator.{v}"}, allowed.keys()
    shore = _allowed_puts(FLEET_DIR / "shore.json5")
    for v in vehicles:
        link = shore[f"link_emu.{v}"]
        for key in _owns("shore", v)["link_emu"]:
            assert any(k.includes(zenoh.KeyExpr(key)) for k in link), (v, key)
        for other in vehicles:
            if other != v:
                assert not any(k.intersects(zenoh.KeyExpr(f"uvla/shore/{other}/**")) for k in link), (
                    v,
                    other,
                )
        for key in _owns("shore", v)["brain_gateway"]:  # the one gateway plans for every vehicle
            assert any(k.includes(zenoh.KeyExpr(key)) for k in shore["brain_gateway"]), (v, key)
    assert "link_emu" not in shore  # no identity of the single-vehicle layout speaks for the fleet


def test_committed_fleet_configs_are_what_the_generator_writes(tmp_path: Path) -> None:
    mod = build_fleet()
    written = mod.write(mod.EXAMPLE, tmp_path)
    committed = sorted(p.name for p in FLEET_DIR.glob("*.json5"))
    assert sorted(p.name for p in written) == committed
    for p in written:
        assert p.read_text() == (FLEET_DIR / p.name).read_text(), (
            f"regenerate: python deploy/zenoh/build_fleet.py ({p.name})"
        )
        zenoh.Config.from_file(str(p))
    with pytest.raises(ValueError, match="vehicle id"):
        mod.vehicle_config("auv/1")


def test_make_certs_issues_per_vehicle_identities_and_refuses_a_bad_id(tmp_path: Path) -> None:
    import os

    s = make_secrets(tmp_path / "s", 1, 2, vehicles="auv7")
    subject = subprocess.run(
        [
            "openssl",
            "x509",
            "-noout",
            "-subject",
            "-in",
            str(s.bundle("shore", "link_emu.auv7") / "cert.pem"),
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "shore.link_emu.auv7" in subject
    assert (s.bundle("vehicle", "cerebellum.auv7") / "zenoh.json5").exists()
    assert (s.deployed / "vehicle" / "router.auv7" / "router.pem").exists()
    assert (s.bundle("vehicle", "cerebellum") / "zenoh.json5").exists()  # the single-vehicle layout stays
    bad = subprocess.run(
        ["bash", str(DEPLOY / "make_certs.sh"), str(tmp_path / "bad")],
        capture_output=True,
        text=True,
        env={**os.environ, "VEHICLES": "auv0 ../x"},
    )
    assert bad.returncode == 2 and "vehicle id" in bad.stderr
