"""Typed publish/subscribe on the key registry, over Zenoh or in memory (for unit tests).

Receiving: a Zenoh callback only copies the payload, decodes it and appends it to an inbox (a
ring of one for latest-only delivery, a bounded FIFO for queued). It never blocks and never
calls Zenoh, so a slow service cannot stall the session's receive path. Delivery is the topic's
default (shared/keys.py) unless a subscription asks for another: the MPC takes every `nav/state`
sample (`delivery=Delivery.QUEUED`), which is latest-only for everyone else. A payload that does not
decode is dropped, counted in `uvla_messages_rejected_total{key,reason}` and logged once per key
and reason; the service keeps running.
"""

from __future__ import annotations

import abc
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from shared import metrics
from shared.config import BusConfig
from shared.keys import Delivery, Topic, format_key, health_key, health_wildcard
from shared.wire import DecodeError, Message, decode, encode

M = TypeVar("M", bound=Message)
log = logging.getLogger("uvla.bus")

MSGPACK = "application/msgpack"
RawHandler = Callable[[str, bytes], None]


class Inbox(Generic[M]):
    """Decoded messages of one subscription. Latest-only keeps the newest; queued keeps order."""

    def __init__(
        self,
        topic: Topic[M],
        key: str,
        depth: int,
        activity: threading.Event,
        delivery: Delivery | None = None,
    ) -> None:
        self.topic = topic
        self.key = key
        self.delivery = topic.delivery if delivery is None else delivery
        self.latest_only = self.delivery is Delivery.LATEST
        self._q: deque[M] = deque(maxlen=1 if self.latest_only else depth)
        self._cond = threading.Condition()
        self._activity = activity
        self._last: M | None = None
        self.received = 0
        self.dropped = 0

    def _push(self, msg: M) -> None:
        with self._cond:
            if not self.latest_only and len(self._q) == self._q.maxlen:
                self.dropped += 1
                metrics.MESSAGES_DROPPED.labels(self.key).inc()
            self._q.append(msg)
            self._last = msg
            self.received += 1
            self._cond.notify_all()
        self._activity.set()

    def take(self) -> M | None:
        """The next message (newest for latest-only, oldest for queued), or None."""
        with self._cond:
            return self._q.popleft() if self._q else None

    def drain(self) -> list[M]:
        with self._cond:
            out = list(self._q)
            self._q.clear()
            return out

    def last(self) -> M | None:
        """The newest message ever received (not consumed by take)."""
        return self._last

    def wait(self, timeout_s: float, stop: threading.Event | None = None) -> M | None:
        """take(), waiting up to timeout_s (in bounded slices, so `stop` is seen)."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while not self._q:
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.05))
            return self._q.popleft()

    def __len__(self) -> int:
        return len(self._q)


class RawInbox:
    """Undecoded (key, payload) pairs of a wildcard subscription, in arrival order."""

    def __init__(self, depth: int, activity: threading.Event) -> None:
        self._q: deque[tuple[str, bytes]] = deque(maxlen=depth)
        self._cond = threading.Condition()
        self._activity = activity
        self.received = 0
        self.dropped = 0

    def _push(self, key: str, data: bytes) -> None:
        with self._cond:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append((key, data))
            self.received += 1
            self._cond.notify_all()
        self._activity.set()

    def take(self) -> tuple[str, bytes] | None:
        with self._cond:
            return self._q.popleft() if self._q else None

    def wait(self, timeout_s: float, stop: threading.Event | None = None) -> tuple[str, bytes] | None:
        end = time.monotonic() + timeout_s
        with self._cond:
            while not self._q:
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                self._cond.wait(min(left, 0.05))
            return self._q.popleft()

    def __len__(self) -> int:
        return len(self._q)


class Publisher(Generic[M]):
    """Publishes one topic's messages; encoding validates them (EncodeError on NaN etc.)."""

    def __init__(self, bus: Bus, topic: Topic[M], key: str) -> None:
        self._bus = bus
        self.topic = topic
        self.key = key
        self._counter = metrics.MESSAGES_PUBLISHED.labels(key)

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.topic.msg):
            raise TypeError(f"{self.key} carries {self.topic.msg.__name__}, not {type(msg).__name__}")
        self._bus._put_raw(self.key, encode(msg), self.topic.delivery)
        self._counter.inc()


class Bus(abc.ABC):
    """Typed access to the key registry. Use `ZenohBus.open(cfg)` or `MemoryBus()`."""

    def __init__(self, vehicle_id: str, key_prefix: str = "", queue_depth: int = 1024) -> None:
        self.vehicle_id = vehicle_id
        self.key_prefix = key_prefix
        self.queue_depth = queue_depth
        self.activity = threading.Event()  # set whenever any inbox receives something
        self._logged: set[tuple[str, str]] = set()
        self._publishers: dict[str, Publisher[Any]] = {}
        self._lock = threading.Lock()
        self.rejected = 0

    # -- keys
    def key(self, topic: Topic[Any]) -> str:
        return topic.key(self.vehicle_id, self.key_prefix)

    def key_of(self, template: str) -> str:
        return format_key(template, self.vehicle_id, self.key_prefix)

    def health_key(self, service: str) -> str:
        return health_key(self.vehicle_id, service, self.key_prefix)

    # -- typed pub/sub
    def publisher(self, topic: Topic[M], *, vehicle: str | None = None) -> Publisher[M]:
        """`vehicle`: another vehicle's key of the topic (the shore gateway answers a whole fleet)."""
        key = self.key(topic) if vehicle is None else topic.key(vehicle, self.key_prefix)
        with self._lock:
            pub = self._publishers.get(key)
            if pub is None:
                pub = Publisher(self, topic, key)
                self._declare_publisher(key, topic.delivery)
                self._publishers[key] = pub
        return pub

    def publish(self, topic: Topic[M], msg: M) -> None:
        self.publisher(topic).put(msg)

    def subscribe(
        self,
        topic: Topic[M],
        depth: int | None = None,
        *,
        delivery: Delivery | None = None,
        wake: bool = True,
    ) -> Inbox[M]:
        """An inbox for `topic`; `delivery` None takes the topic's default (latest-only or queued).

        `wake=False`: an arrival does not set `activity` (a value read when the service next runs,
        such as the clock's mode beside the states it answers, need not wake it 50 times a second).
        """
        key = self.key(topic)
        activity = self.activity if wake else threading.Event()
        inbox: Inbox[M] = Inbox(topic, key, depth or self.queue_depth, activity, delivery)
        received = metrics.MESSAGES_RECEIVED.labels(key)

        def on_payload(sample_key: str, data: bytes) -> None:
            try:
                msg = decode(topic.msg, data)
            except DecodeError as e:
                self.reject(sample_key, e.reason, e.detail)
                return
            received.inc()
            inbox._push(msg)

        self._subscribe_raw(key, on_payload)
        return inbox

    def on_message(self, topic: Topic[M], handler: Callable[[M], None]) -> None:
        """Call `handler` for each decoded message. It runs on the receive thread: keep it tiny."""
        key = self.key(topic)
        received = metrics.MESSAGES_RECEIVED.labels(key)

        def on_payload(sample_key: str, data: bytes) -> None:
            try:
                msg = decode(topic.msg, data)
            except DecodeError as e:
                self.reject(sample_key, e.reason, e.detail)
                return
            received.inc()
            handler(msg)

        self._subscribe_raw(key, on_payload)

    def reject(self, key: str, reason: str, detail: str = "") -> None:
        """Count (and log once per key and reason) a message that was dropped as invalid."""
        self.rejected += 1
        metrics.MESSAGES_REJECTED.labels(key, reason).inc()
        if (key, reason) not in self._logged:
            self._logged.add((key, reason))
            log.warning("rejected message", extra={"key": key, "reason": reason, "detail": detail[:300]})

    def wait_activity(self, timeout_s: float) -> bool:
        """Block until any inbox receives something (or timeout); clears the flag."""
        got = self.activity.wait(timeout_s)
        self.activity.clear()
        return got

    # -- raw bytes (the link emulator forwards payloads byte-exact)
    def subscribe_raw(self, key_expr: str, depth: int | None = None) -> RawInbox:
        inbox = RawInbox(depth or self.queue_depth, self.activity)
        self._subscribe_raw(key_expr, inbox._push)
        return inbox

    def publish_raw(self, key: str, data: bytes, queued: bool = True) -> None:
        self._put_raw(key, data, Delivery.QUEUED if queued else Delivery.LATEST)

    # -- liveliness
    def declare_token(self, service: str) -> Any:
        return self._declare_token(self.health_key(service))

    @abc.abstractmethod
    def on_liveliness(self, key_expr: str, handler: Callable[[str, bool], None]) -> None:
        """handler(key, alive) for tokens appearing (those already there included) and disappearing."""

    def alive_services(self, timeout_s: float = 1.0) -> set[str]:
        """Names of services whose health token is visible (on this bus's vehicle and prefix)."""
        from shared.keys import parse_health_key

        out = set()
        for key in self._liveliness_get(health_wildcard(self.key_prefix), timeout_s):
            try:
                vehicle, service = parse_health_key(key)
            except ValueError:
                continue
            if vehicle == self.vehicle_id:
                out.add(service)
        return out

    # -- transport hooks
    @abc.abstractmethod
    def _declare_publisher(self, key: str, delivery: Delivery) -> None:
        """Transport hook."""

    @abc.abstractmethod
    def _put_raw(self, key: str, data: bytes, delivery: Delivery) -> None:
        """Transport hook."""

    @abc.abstractmethod
    def _subscribe_raw(self, key_expr: str, handler: RawHandler) -> None:
        """Transport hook."""

    @abc.abstractmethod
    def _declare_token(self, key: str) -> Any:
        """Transport hook."""

    @abc.abstractmethod
    def _liveliness_get(self, key_expr: str, timeout_s: float) -> list[str]:
        """Transport hook."""

    def close(self) -> None:  # noqa: B027 - a transport with nothing to release keeps this
        """Release the transport (the Zenoh session); a MemoryBus has nothing to release."""

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """A zenoh.Config from BusConfig. With a JSON5 file, its mode and endpoints are used as they are."""
    if cfg.zenoh_config_file:
        c = zenoh.Config.from_file(cfg.zenoh_config_file)
        return c
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(cfg.mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    if cfg.connect:
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        c.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    if cfg.mode == "client" or cfg.connect:
        c.insert_json5("connect/timeout_ms", json.dumps(cfg.connect_timeout_ms))
        c.insert_json5("connect/exit_on_failure", json.dumps(cfg.connect_timeout_ms >= 0))
        # The whole object: insert_json5 cannot create keys under a null parent.
        c.insert_json5(
            "connect/retry",
            json.dumps({"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2}),
        )
    return c


class ZenohBus(Bus):
    """The bus over a Zenoh session (client or peer)."""

    def __init__(self, session: zenoh.Session, cfg: BusConfig) -> None:
        super().__init__(cfg.vehicle_id, cfg.key_prefix, cfg.queue_depth)
        self.session = session
        self._zpubs: dict[str, zenoh.Publisher] = {}
        self._entities: list[Any] = []
        self._closed = False

    @classmethod
    def open(cls, cfg: BusConfig) -> ZenohBus:
        try:
            session = zenoh.open(zenoh_config(cfg))
        except zenoh.ZError as e:
            raise ConnectionError(
                f"cannot open a Zenoh session ({cfg.mode} -> {list(cfg.connect)}): {e}"
            ) from None
        return cls(session, cfg)

    def _declare_publisher(self, key: str, delivery: Delivery) -> None:
        queued = delivery is Delivery.QUEUED
        self._zpubs[key] = self.session.declare_publisher(
            key,
            encoding=zenoh.Encoding(MSGPACK),
            # Commands must not be dropped under load; sensor streams must never block the sender.
            congestion_control=zenoh.CongestionControl.BLOCK if queued else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.INTERACTIVE_HIGH if queued else zenoh.Priority.DATA,
        )

    def _put_raw(self, key: str, data: bytes, delivery: Delivery) -> None:
        if self._closed:
            return
        pub = self._zpubs.get(key)
        if pub is None:
            self.session.put(key, data, encoding=zenoh.Encoding(MSGPACK))
        else:
            pub.put(data)

    def _subscribe_raw(self, key_expr: str, handler: RawHandler) -> None:
        def cb(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            try:
                handler(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a handler bug must not kill the receive thread
                log.exception("subscriber handler failed", extra={"key": key_expr})

        # On the network thread (not one Python thread per subscriber, zenoh's default): samples reach
        # the inboxes in arrival order across subscriptions, which lockstep relies on (a motion command
        # sent before a clock release is in the MPC's inbox before the state that release lets out).
        self._entities.append(
            self.session.declare_subscriber(key_expr, zenoh.handlers.Callback(cb, indirect=False))
        )

    def _declare_token(self, key: str) -> Any:
        tok = self.session.liveliness().declare_token(key)
        self._entities.append(tok)
        return tok

    def _liveliness_get(self, key_expr: str, timeout_s: float) -> list[str]:
        out = []
        for reply in self.session.liveliness().get(key_expr, timeout=timeout_s):
            if reply.ok is not None:
                out.append(str(reply.ok.key_expr))
        return out

    def on_liveliness(self, key_expr: str, handler: Callable[[str, bool], None]) -> None:
        def cb(sample: zenoh.Sample) -> None:
            handler(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(self.session.liveliness().declare_subscriber(key_expr, cb, history=True))

    def declare_queryable(self, key: str, handler: Callable[[bytes], bytes]) -> None:
        """Answer queries on `key` with handler(payload) -> reply payload."""

        def cb(query: zenoh.Query) -> None:
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                query.reply(query.key_expr, handler(payload), encoding=zenoh.Encoding(MSGPACK))
            except Exception as e:
                log.exception("queryable failed", extra={"key": key})
                query.reply_err(str(e)[:200])
            finally:
                query.drop()  # keeping a Query alive makes the remote get() wait for its timeout

        self._entities.append(self.session.declare_queryable(key, cb))

    def get(self, key: str, payload: bytes = b"", timeout_s: float = 2.0) -> list[bytes]:
        out = []
        for reply in self.session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                out.append(reply.ok.payload.to_bytes())
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.session.close()  # undeclares everything; callback threads end so the process can exit
        except zenoh.ZError:
            log.warning("error while closing the zenoh session")


class MemoryBus(Bus):
    """An in-process bus with the same semantics, for unit tests of services' step logic.

    Delivery is synchronous (on the publisher's thread) so a test is deterministic.
    """

    def __init__(self, vehicle_id: str = "auv0", key_prefix: str = "", queue_depth: int = 1024) -> None:
        super().__init__(vehicle_id, key_prefix, queue_depth)
        # (key expression, raw handler, None) or (key expression, None, (message class, typed handler))
        self._subs: list[
            tuple[zenoh.KeyExpr, RawHandler | None, tuple[type[Message], Callable[[Any], None]] | None]
        ] = []
        self._matching: dict[str, list[Any]] = {}  # key -> its subscribers, rebuilt when one is added
        self._tokens: set[str] = set()
        self._token_watchers: list[tuple[zenoh.KeyExpr, Callable[[str, bool], None]]] = []
        self.sent: list[tuple[str, bytes]] = []

    def subscribe(
        self,
        topic: Topic[M],
        depth: int | None = None,
        *,
        delivery: Delivery | None = None,
        wake: bool = True,
    ) -> Inbox[M]:
        key = self.key(topic)
        activity = self.activity if wake else threading.Event()
        inbox: Inbox[M] = Inbox(topic, key, depth or self.queue_depth, activity, delivery)
        self._subscribe_typed(key, topic.msg, inbox._push)
        return inbox

    def on_message(self, topic: Topic[M], handler: Callable[[M], None]) -> None:
        self._subscribe_typed(self.key(topic), topic.msg, handler)

    def _subscribe_typed(self, key: str, cls: type[Message], deliver: Callable[[Any], None]) -> None:
        # Same behaviour as Bus.subscribe / on_message (decode, count, reject per subscriber), but a
        # payload is decoded once per class and the (frozen) message is shared by its subscribers.
        received = metrics.MESSAGES_RECEIVED.labels(key)

        def counted(msg: Any) -> None:
            received.inc()
            deliver(msg)

        self._add_sub(key, None, (cls, counted))

    def _declare_publisher(self, key: str, delivery: Delivery) -> None:
        pass

    def _put_raw(self, key: str, data: bytes, delivery: Delivery) -> None:
        self.sent.append((key, data))
        subs = self._matching.get(key)
        if subs is None:
            ke = zenoh.KeyExpr(key)
            subs = self._matching[key] = [(h, t) for expr, h, t in self._subs if expr.intersects(ke)]
        decoded: dict[type[Message], Any] = {}  # class -> message, or the DecodeError it raised
        for handler, typed in subs:
            if handler is not None:
                handler(key, data)
                continue
            cls, deliver = typed
            msg = decoded.get(cls)
            if msg is None:
                try:
                    msg = decode(cls, data)
                except DecodeError as e:
                    msg = e
                decoded[cls] = msg
            if isinstance(msg, DecodeError):
                self.reject(key, msg.reason, msg.detail)
            else:
                deliver(msg)

    def _subscribe_raw(self, key_expr: str, handler: RawHandler) -> None:
        self._add_sub(key_expr, handler, None)

    def _add_sub(self, key_expr: str, handler: RawHandler | None, typed: Any) -> None:
        self._subs.append((zenoh.KeyExpr(key_expr), handler, typed))
        self._matching.clear()

    def _declare_token(self, key: str) -> Any:
        self._tokens.add(key)
        ke = zenoh.KeyExpr(key)
        for watched, handler in list(self._token_watchers):
            if watched.intersects(ke):
                handler(key, True)
        return key

    def on_liveliness(self, key_expr: str, handler: Callable[[str, bool], None]) -> None:
        ke = zenoh.KeyExpr(key_expr)
        self._token_watchers.append((ke, handler))
        for t in sorted(self._tokens):
            if ke.intersects(zenoh.KeyExpr(t)):
                handler(t, True)

    def _liveliness_get(self, key_expr: str, timeout_s: float) -> list[str]:
        ke = zenoh.KeyExpr(key_expr)
        return [t for t in self._tokens if ke.intersects(zenoh.KeyExpr(t))]

    def sent_on(self, topic: Topic[M]) -> list[M]:
        """Every message published on `topic` so far, decoded (test helper)."""
        key = self.key(topic)
        return [decode(topic.msg, d) for k, d in self.sent if k == key]
