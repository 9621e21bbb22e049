"""Fleet figures: the one shore gateway's plan throughput with 1 and with 3 vehicles asking at once.

- `gateway_plans_per_s_1_vehicle`, `gateway_plans_per_s_3_vehicles`: the shore side as deployed
  (router, embedded model server, brain gateway with `workers` = vehicles, real processes on
  loopback); each vehicle publishes PLANS_PER_VEHICLE plan requests with distinct ids on its own
  key space (uvla/shore/<v>/uplink/plan_request) as fast as the gateway answers them, one in
  flight per vehicle as a cerebellum has; plans answered per wall second from the first request
  to the last plan. The ratio `gateway_fleet_speedup_3_vehicles` is from the same run.
- `gateway_fleet_crosstalk`: plans that arrived on a vehicle's key space for a request another
  vehicle made (must be 0).

Each vehicle's mission outcome against its single-vehicle run is shown by tests/mission/test_fleet.py
(`uvla fleet`, lockstep: a vehicle's time is its own simulator's).
"""

from __future__ import annotations

import re
import tempfile
import threading
import time
from pathlib import Path

from bench.common import record
from shared import keys
from shared.bus import ZenohBus
from shared.messages import Plan, PlanRequest
from tests.support import bus_config, start_router, start_service, unique_prefix

MISSION = "Go to the farthest pillar while avoiding the middle one."
PLANS_PER_VEHICLE = 12
REPLY_TIMEOUT_S = 30.0


def _vehicle(bus_cfg: object, vehicle: str, base_id: int, out: dict[str, object]) -> None:
    """One vehicle: a request, wait for its plan, the next; records its plans and any stranger's."""
    got: list[Plan] = []
    foreign = 0
    with ZenohBus.open(bus_cfg) as bus:  # type: ignore[arg-type]
        plans = bus.subscribe(keys.SHORE_PLAN)
        time.sleep(0.3)  # the subscription reaches the router before the first answer can
        for i in range(PLANS_PER_VEHICLE):
            rid = base_id + i
            bus.publish(keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=rid, mission=MISSION))
            deadline = time.monotonic() + REPLY_TIMEOUT_S
            while time.monotonic() < deadline:
                p = plans.wait(0.2)
                if p is None:
                    continue
                if p.request_id == rid:
                    got.append(p)
                    break
                foreign += 1
    out[vehicle] = (len(got), foreign, time.perf_counter())


def plans_per_s(n_vehicles: int, tmp: Path) -> tuple[float, int]:
    router = start_router()
    prefix = unique_prefix()
    model = start_service(
        "services.heuristic_vlm", router, prefix, tmp, args=["--set", "port=0"], vehicle="shore"
    )
    try:
        m = re.search(r'"http_port": (\d+)', model.log())
        assert m, model.log()[-2000:]
        url = f"http://127.0.0.1:{m.group(1)}/v1"
        gw = start_service(
            "services.brain_gateway",
            router,
            prefix,
            tmp,
            vehicle="shore",
            args=["--set", f"vlm.base_url={url}", "--set", f"workers={n_vehicles}"],
        )
        try:
            out: dict[str, object] = {}
            vehicles = [f"auv{i}" for i in range(n_vehicles)]
            threads = [
                threading.Thread(
                    target=_vehicle, args=(bus_config(router, prefix, v), v, 1000 * (i + 1), out)
                )
                for i, v in enumerate(vehicles)
            ]
            t0 = time.perf_counter()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            answered = sum(int(out[v][0]) for v in vehicles)  # type: ignore[index]
            foreign = sum(int(out[v][1]) for v in vehicles)  # type: ignore[index]
            t_end = max(float(out[v][2]) for v in vehicles)  # type: ignore[index]
            # Each vehicle waits 0.3 s for its subscription before its first request.
            return answered / (t_end - t0 - 0.3), foreign
        finally:
            gw.stop()
    finally:
        model.stop()
        router.stop()


def main() -> None:
    with tempfile.TemporaryDirectory(prefix="uvla-bench-fleet-") as d:
        for sub in ("one", "three"):
            (Path(d) / sub).mkdir()
        one, f1 = plans_per_s(1, Path(d) / "one")
        three, f3 = plans_per_s(3, Path(d) / "three")
    print(
        f"  gateway: {one:.1f} plans/s with 1 vehicle, {three:.1f} with 3 ({three / one:.2f}x); "
        f"foreign plans {f1 + f3}"
    )
    record(
        {
            "gateway_plans_per_s_1_vehicle": (one, "plans/s"),
            "gateway_plans_per_s_3_vehicles": (three, "plans/s"),
            "gateway_fleet_speedup_3_vehicles": (three / one, "x"),
            "gateway_fleet_crosstalk": (float(f1 + f3), "plans"),
        }
    )


if __name__ == "__main__":
    main()
