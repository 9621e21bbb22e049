"""Fair sharing of the shore gateway between vehicles: per-vehicle queues served round robin. No I/O.

A fleet shares one gateway (one cloud model). Each vehicle's plan requests wait in its own FIFO;
the next one planned comes from the next vehicle in turn that has one waiting, and a vehicle has
at most one request being planned at a time (its requests are answered in order), so a vehicle
that floods requests gets its turn and no more, and a vehicle whose plans are slow to make holds
one of the gateway's workers, never all of them. The queues are bounded: a vehicle's own queue
(`max_per_vehicle`) and all of them together (`max_total`); when everything is full, a request of a
vehicle with fewer waiting pushes out the newest request of the vehicle with the most, so a
flood cannot lock the others out. Every request turned away is returned to the caller, who
answers it (the vehicle asks again later) and counts it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")

VEHICLE_QUEUE_FULL = "vehicle_queue_full"  # this vehicle already has max_per_vehicle waiting
QUEUE_FULL = "queue_full"  # every queue together is full and this vehicle has the most waiting
PUSHED_OUT = "pushed_out"  # made room for a vehicle with fewer waiting
TOO_MANY_VEHICLES = "too_many_vehicles"  # more vehicles waiting at once than max_vehicles


@dataclass(frozen=True)
class Turned:
    """A request that will not be planned: whose, which, and why."""

    vehicle: str
    item: object
    reason: str


class FairQueue(Generic[T]):
    """Per-vehicle FIFO queues, served round robin, at most one request in flight per vehicle."""

    def __init__(self, max_per_vehicle: int, max_total: int, max_vehicles: int = 64) -> None:
        if max_per_vehicle < 1 or max_total < max_per_vehicle or max_vehicles < 1:
            raise ValueError("need max_per_vehicle >= 1, max_total >= max_per_vehicle, max_vehicles >= 1")
        self.max_per_vehicle = max_per_vehicle
        self.max_total = max_total
        self.max_vehicles = max_vehicles
        self._queues: dict[str, deque[T]] = {}
        self._turn: deque[str] = deque()  # vehicles with something queued, the next to serve first
        self._in_flight: set[str] = set()
        self._total = 0

    def offer(self, vehicle: str, item: T) -> list[Turned]:
        """Queue `item` for `vehicle`; returns what was turned away (this item, or one pushed out)."""
        q = self._queues.get(vehicle)
        if q is None:
            if len(self._queues) >= self.max_vehicles:
                return [Turned(vehicle, item, TOO_MANY_VEHICLES)]
            q = self._queues[vehicle] = deque()
            self._turn.append(vehicle)
        if len(q) >= self.max_per_vehicle:
            return [Turned(vehicle, item, VEHICLE_QUEUE_FULL)]
        turned: list[Turned] = []
        if self._total >= self.max_total:
            longest = max(self._queues, key=lambda v: len(self._queues[v]))
            if len(self._queues[longest]) <= len(q):
                self._forget_if_empty(vehicle)
                return [Turned(vehicle, item, QUEUE_FULL)]
            turned.append(Turned(longest, self._queues[longest].pop(), PUSHED_OUT))
            self._total -= 1
            self._forget_if_empty(longest)
        q.append(item)
        self._total += 1
        return turned

    def take(self) -> tuple[str, T] | None:
        """The next request to plan (marked in flight for its vehicle), or None if none may start."""
        for _ in range(len(self._turn)):
            vehicle = self._turn[0]
            self._turn.rotate(-1)  # served or not, it goes to the back: the others come first
            q = self._queues[vehicle]
            if q and vehicle not in self._in_flight:
                self._in_flight.add(vehicle)
                self._total -= 1
                return vehicle, q.popleft()
        return None

    def done(self, vehicle: str) -> None:
        """The vehicle's request in flight is answered: its next one may start."""
        self._in_flight.discard(vehicle)
        self._forget_if_empty(vehicle)

    def depth(self, vehicle: str) -> int:
        q = self._queues.get(vehicle)
        return len(q) if q is not None else 0

    def vehicles(self) -> list[str]:
        return list(self._queues)

    def __len__(self) -> int:
        return self._total

    def _forget_if_empty(self, vehicle: str) -> None:
        # A vehicle with nothing waiting or planned leaves the round (and the max_vehicles count).
        q = self._queues.get(vehicle)
        if q is not None and not q and vehicle not in self._in_flight:
            del self._queues[vehicle]
            self._turn.remove(vehicle)
