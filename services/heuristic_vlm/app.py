"""The OpenAI-compatible WSGI app of the embedded model (`uvla-heuristic`), no sockets here.

Routes: `POST /v1/chat/completions` (plain, and `stream: true` as server-sent events with
`reasoning_content` deltas like DashScope/vLLM reasoning models), `GET /v1/models`,
`GET /v1/models/{id}`, `GET /health`. Requests are checked as OpenAI's API checks them: what it
rejects (no model, an unknown `response_format` type, `n` > 1, an image that does not decode) gets
a 400 in OpenAI's error shape, never a made-up answer.
The role is read from the system prompt: the planner prompt asks for "sub_tasks", the executor
prompt for "decision". Fault injection (seeded) lets tests drive the client's fallbacks against a
real server: added latency, HTTP errors, malformed replies, a server that rejects
`response_format`, a server that only streams.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import logging
import random
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import numpy as np
from prometheus_client import Counter, Histogram

from services.heuristic_vlm.planner import make_plan
from services.heuristic_vlm.policy import PolicyParams, decide, read_prompt
from services.heuristic_vlm.sonar_view import find_contacts
from services.heuristic_vlm.vision import decode_image
from shared import frames
from shared.config import ConfigError
from shared.sonar_fan import parse_description
from shared.text import unquoted
from shared.vlm.replies import spec_json

log = logging.getLogger("uvla.heuristic_vlm")

REQUESTS = Counter("uvla_heuristic_vlm_requests_total", "Chat requests answered", ["role", "status"])
REQUEST_SECONDS = Histogram(
    "uvla_heuristic_vlm_request_seconds",
    "Time to compute one answer (injected delay excluded)",
    ["role"],
    buckets=(0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0),
)
FAULTS = Counter("uvla_heuristic_vlm_faults_total", "Injected faults", ["kind"])
IMAGES_REJECTED = Counter(
    "uvla_heuristic_vlm_images_rejected_total", "Request images refused (HTTP 400)", ["reason"]
)

MAX_BODY_BYTES = 32 * 1024 * 1024
IMAGE_TOKENS = 256  # rough per-image token charge reported in `usage`

StartResponse = Callable[..., Any]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Faults:
    """Injected faults; also the service's `[heuristic_vlm.faults]` config table."""

    fail_rate: float = 0.0  # share of chat requests answered with `error_status`
    error_status: int = 500
    delay_s: float = 0.0  # added before every chat answer (a delay beyond the client's timeout = a timeout)
    garbage_rate: float = 0.0  # share of answers whose content is malformed
    seed: int = 0
    reject_response_format: bool = False  # 400 on requests that carry response_format
    stream_only: bool = False  # 400 on non-streamed requests (as DashScope does for QVQ-Max)

    def __post_init__(self) -> None:
        for name in ("fail_rate", "garbage_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name}: must be in [0, 1]")
        if not 400 <= self.error_status <= 599:
            raise ConfigError("error_status: must be an HTTP error status (400..599)")
        if self.delay_s < 0:
            raise ConfigError("delay_s: must be >= 0")


class ApiError(Exception):
    """An answer in OpenAI's error shape: `{"error": {"message", "type", "param", "code"}}`."""

    def __init__(self, status: int, message: str, param: str = "", code: str = "") -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.param = param
        self.code = code


_STATUS_TEXT = {
    200: "OK",
    400: "Bad Request",
    404: "Not Found",
    405: "Method Not Allowed",
    413: "Payload Too Large",
    429: "Too Many Requests",
    500: "Internal Server Error",
    502: "Bad Gateway",
    503: "Service Unavailable",
}


def _status_line(code: int) -> str:
    return f"{code} {_STATUS_TEXT.get(code, 'Error')}"


def _estimate_tokens(text: str) -> int:
    return max(1, len(text) // 4)


RESPONSE_FORMATS = ("text", "json_object", "json_schema")  # what OpenAI's API accepts


@dataclasses.dataclass(frozen=True)
class Parsed:
    system: str
    user: str
    images: tuple[bytes, ...]
    stream: bool
    include_usage: bool
    has_response_format: bool
    image_parts: tuple[str, ...] = ()  # where each image was, e.g. "messages[1].content[1]"


def _check_options(body: dict[str, Any]) -> None:
    n = body.get("n", 1)
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ApiError(
            400, f"Invalid value for 'n': {n!r}; it must be an integer >= 1.", "n", "invalid_value"
        )
    if n is not None and n > 1:
        raise ApiError(
            400,
            f"n = {n}: this server returns one choice per request (n must be 1).",
            "n",
            "unsupported_value",
        )
    fmt = body.get("response_format")
    if fmt is None:
        return
    if not isinstance(fmt, dict):
        raise ApiError(
            400, "response_format: must be an object with a 'type'.", "response_format", "invalid_type"
        )
    kind = fmt.get("type")
    if kind not in RESPONSE_FORMATS:
        raise ApiError(
            400,
            f"Invalid value: {kind!r}. Supported values are: 'json_object', 'json_schema', and 'text'.",
            "response_format.type",
            "invalid_value",
        )
    if kind == "json_schema":
        spec = fmt.get("json_schema")
        if not isinstance(spec, dict) or not isinstance(spec.get("name"), str) or not spec["name"]:
            raise ApiError(
                400,
                "Missing required parameter: 'response_format.json_schema.name'.",
                "response_format.json_schema.name",
                "missing_required_parameter",
            )


def parse_request(body: Any, model_id: str) -> Parsed:
    if not isinstance(body, dict):
        raise ApiError(400, "the request body must be a JSON object")
    model = body.get("model")
    if not isinstance(model, str) or not model:
        raise ApiError(400, "you must provide a model parameter", "model", "missing_required_parameter")
    if model != model_id:
        raise ApiError(
            404,
            f"The model `{model}` does not exist; this server serves `{model_id}`.",
            "model",
            "model_not_found",
        )
    messages = body.get("messages")
    if messages is None:
        raise ApiError(
            400, "Missing required parameter: 'messages'.", "messages", "missing_required_parameter"
        )
    if not isinstance(messages, list) or not messages:
        raise ApiError(400, "messages: a non-empty list is required", "messages", "invalid_value")
    _check_options(body)
    system: list[str] = []
    user: list[str] = []
    images: list[bytes] = []
    image_parts: list[str] = []
    for i, m in enumerate(messages):
        if not isinstance(m, dict) or m.get("role") not in ("system", "user", "assistant", "developer"):
            raise ApiError(400, f"messages[{i}]: needs a role of system, user or assistant", "messages")
        content = m.get("content")
        texts: list[str] = []
        if isinstance(content, str):
            texts.append(content)
        elif isinstance(content, list):
            for j, part in enumerate(content):
                if not isinstance(part, dict):
                    raise ApiError(400, f"messages[{i}].content[{j}]: must be an object", "messages")
                if part.get("type") == "text":
                    texts.append(str(part.get("text", "")))
                elif part.get("type") == "image_url":
                    url = (
                        (part.get("image_url") or {}).get("url", "")
                        if isinstance(part.get("image_url"), dict)
                        else ""
                    )
                    images.append(_decode_data_url(url, f"messages[{i}].content[{j}]"))
                    image_parts.append(f"messages[{i}].content[{j}]")
                else:
                    raise ApiError(
                        400, f"messages[{i}].content[{j}]: unsupported part type {part.get('type')!r}"
                    )
        elif content is not None:
            raise ApiError(400, f"messages[{i}].content: must be a string or a list of parts", "messages")
        if m["role"] in ("system", "developer"):
            system.extend(texts)
        elif m["role"] == "user":
            user.extend(texts)
    stream = body.get("stream", False)
    if not isinstance(stream, bool):
        raise ApiError(400, "stream: must be a boolean", "stream")
    opts = body.get("stream_options") or {}
    return Parsed(
        system="\n".join(system),
        user="\n".join(user),
        images=tuple(images),
        stream=stream,
        include_usage=bool(isinstance(opts, dict) and opts.get("include_usage")),
        has_response_format=body.get("response_format") is not None,
        image_parts=tuple(image_parts),
    )


def decoded_images(req: Parsed) -> list[np.ndarray]:
    """Every image of the request decoded, or a 400 naming the one that does not decode."""
    out = []
    for where, data in zip(req.image_parts, req.images, strict=True):
        img = decode_image(data)
        if img is None:
            raise ApiError(
                400,
                f"{where}: the image does not decode (send a JPEG or PNG)",
                "messages",
                "invalid_image_format",
            )
        out.append(img)
    return out


def _decode_data_url(url: str, where: str) -> bytes:
    """The image bytes of a data URL. An image over the pixel limit (by its header: nothing is decoded
    here) is refused before any decode; `decoded_images` then refuses one that does not decode."""
    try:
        data = frames.decode_data_url(url)
    except frames.FrameError as e:
        IMAGES_REJECTED.labels(e.reason).inc()
        note = " (this server reaches no network)" if e.reason == "not_data_url" else ""
        raise ApiError(400, f"{where}: {e.detail}{note}") from None
    try:
        frames.check_image(data)
    except frames.FrameError as e:
        if e.reason in frames.LIMIT_REASONS:
            IMAGES_REJECTED.labels(e.reason).inc()
            raise ApiError(400, f"{where}: the image is refused: {e}") from None
    return data


class HeuristicModel:
    """Prompt + image -> (content, reasoning_content, role). Deterministic; reads nothing else."""

    def __init__(self, params: PolicyParams | None = None) -> None:
        self.params = params or PolicyParams()

    @staticmethod
    def role_of(system: str) -> str:
        if '"sub_tasks"' in system:
            return "planner"
        if '"decision"' in system:
            return "executor"
        return "chat"

    def answer(self, req: Parsed, images: Sequence[np.ndarray] = ()) -> tuple[str, str, str]:
        """`images`: the request's images, decoded (`decoded_images`)."""
        role = self.role_of(req.system)
        if role == "planner":
            mission = ""
            for line in req.user.splitlines():
                if line.startswith("Mission:"):
                    mission = unquoted(line[len("Mission:") :])  # the prompt quotes it as a JSON string
                    break
            plan = make_plan(mission or req.user, req.images[0] if req.images else None, self.params.camera)
            content = json.dumps(
                {
                    "reasoning": plan.reasoning,
                    "sub_tasks": [
                        {
                            "instruction": s.instruction,
                            "done_when": s.done_when,
                            **(spec_json(s.spec) if s.spec is not None else {}),
                        }
                        for s in plan.steps
                    ],
                    "refusal": plan.refusal,
                }
            )
            return content, plan.reasoning, role
        if role == "executor":
            view = read_prompt(req.system, req.user)
            # A second image with the prompt's "sonar fan: ..." line is the sonar's (shared/sonar_fan.py).
            geometry = parse_description(req.user, images[1].shape[1]) if len(images) > 1 else None
            contacts = find_contacts(images[1], geometry) if geometry is not None else None
            r = decide(view, images[0] if images else None, self.params, sonar=contacts)
            content = json.dumps(
                {
                    "reasoning": r.reasoning,
                    "decision": r.decision,
                    "velocity": r.velocity,
                    "sub_task_done": r.sub_task_done,
                    "mission_done": r.mission_done,
                    "answer": r.answer,
                }
            )
            return content, r.reasoning, role
        text = (
            "I am uvla-heuristic, a rule-based navigation policy served behind an OpenAI-compatible API. "
            "Send the planner or executor prompts of shared/prompts to get plans and decisions."
        )
        return text, "", role


_GARBAGE: tuple[Callable[[str], str], ...] = (
    lambda c: "I think the vehicle should go forward, but I am not sure.",  # no JSON at all
    lambda c: c[: max(1, len(c) // 2)],  # truncated JSON
    lambda c: c.replace('"decision": "', '"decision": "sideways-').replace(
        '"sub_tasks": [', '"sub_tasks": 7, "x": ['
    ),
    lambda c: "```json\n" + c.replace('"velocity"', '"speed"').replace('"reasoning"', '"thoughts"') + "\n```",
)


class App:
    """The WSGI callable. Thread-safe: the fault RNG and counters sit behind a lock."""

    def __init__(
        self,
        model_id: str = "uvla-heuristic",
        faults: Faults | None = None,
        params: PolicyParams | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.model_id = model_id
        self.faults = faults or Faults()
        self.model = HeuristicModel(params)
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._sleep = sleep

    def __call__(self, environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        method = environ.get("REQUEST_METHOD", "GET")
        path = environ.get("PATH_INFO", "/")
        try:
            if path in ("/health", "/v1/health"):
                return self._json(start_response, 200, {"status": "ok", "model": self.model_id})
            if path == "/v1/models" or path.startswith("/v1/models/"):
                if method != "GET":
                    raise ApiError(405, "use GET")
                if path == "/v1/models":
                    return self._json(start_response, 200, {"object": "list", "data": [self.model_card()]})
                wanted = path[len("/v1/models/") :]
                if wanted != self.model_id:
                    raise ApiError(
                        404,
                        f"The model `{wanted}` does not exist; this server serves `{self.model_id}`.",
                        "model",
                        "model_not_found",
                    )
                return self._json(start_response, 200, self.model_card())
            if path == "/v1/chat/completions":
                if method != "POST":
                    raise ApiError(405, "use POST")
                return self._chat(environ, start_response)
            raise ApiError(404, f"no route {path}")
        except ApiError as e:
            REQUESTS.labels("none", str(e.status)).inc()
            return self._error(start_response, e.status, e.message, e.param, e.code)

    def model_card(self) -> dict[str, Any]:
        """OpenAI's Model object, plus what this model is: rules, not a trained network."""
        return {
            "id": self.model_id,
            "object": "model",
            "created": 0,
            "owned_by": "uvla",
            "description": "A rule-based vision policy (no neural network, no weights) behind an "
            "OpenAI-compatible API: it plans and decides from each request's text and image alone.",
            "rule_based": True,
        }

    def _json(
        self,
        start_response: StartResponse,
        status: int,
        obj: Any,
        headers: list[tuple[str, str]] | None = None,
    ) -> list[bytes]:
        data = json.dumps(obj).encode()
        start_response(
            _status_line(status),
            [("Content-Type", "application/json"), ("Content-Length", str(len(data))), *(headers or [])],
        )
        return [data]

    def _error(
        self, start_response: StartResponse, status: int, message: str, param: str = "", code: str = ""
    ) -> list[bytes]:
        kind = "invalid_request_error" if status < 500 else "server_error"
        body = {"error": {"message": message, "type": kind, "param": param or None, "code": code or None}}
        return self._json(start_response, status, body)

    def _read_body(self, environ: dict[str, Any]) -> Any:
        try:
            length = int(environ.get("CONTENT_LENGTH") or 0)
        except ValueError:
            raise ApiError(400, "bad Content-Length") from None
        if length > MAX_BODY_BYTES:
            raise ApiError(413, f"request body over {MAX_BODY_BYTES} bytes")
        raw = environ["wsgi.input"].read(length) if length > 0 else b""
        try:
            return json.loads(raw)
        except ValueError:
            raise ApiError(400, "the request body is not valid JSON") from None

    def _roll(self, rate: float) -> bool:
        if rate <= 0.0:
            return False
        with self._lock:
            return self._rng.random() < rate

    def _chat(self, environ: dict[str, Any], start_response: StartResponse) -> Iterable[bytes]:
        req = parse_request(self._read_body(environ), self.model_id)
        images = decoded_images(req)
        if self.model.role_of(req.system) == "executor" and not images:
            raise ApiError(
                400,
                "the executor decides from the camera image: the request has no image_url part",
                "messages",
                "missing_required_parameter",
            )
        f = self.faults
        if f.reject_response_format and req.has_response_format:
            FAULTS.labels("reject_response_format").inc()
            raise ApiError(
                400, "response_format of type json_schema is not supported by this server", "response_format"
            )
        if f.stream_only and not req.stream:
            FAULTS.labels("stream_only").inc()
            raise ApiError(
                400, "This model only support stream mode, please enable the stream parameter.", "stream"
            )
        if f.delay_s > 0:
            FAULTS.labels("delay").inc()
            self._sleep(f.delay_s)
        if self._roll(f.fail_rate):
            FAULTS.labels(f"http_{f.error_status}").inc()
            REQUESTS.labels("none", str(f.error_status)).inc()
            return self._error(start_response, f.error_status, "injected failure")
        t0 = time.perf_counter()
        content, reasoning, role = self.model.answer(req, images)
        if self._roll(f.garbage_rate):
            with self._lock:
                mangle = self._rng.choice(_GARBAGE)
            FAULTS.labels("garbage").inc()
            content = mangle(content)
        elapsed = time.perf_counter() - t0
        REQUEST_SECONDS.labels(role).observe(elapsed)
        REQUESTS.labels(role, "200").inc()
        prompt_tokens = _estimate_tokens(req.system + req.user) + IMAGE_TOKENS * len(req.images)
        usage = {
            "prompt_tokens": prompt_tokens,
            "completion_tokens": _estimate_tokens(content + reasoning),
            "total_tokens": prompt_tokens + _estimate_tokens(content + reasoning),
        }
        cid = f"chatcmpl-uvla-{next(self._ids)}"
        created = int(time.time())  # protocol field (Unix seconds), not used for control
        headers = [("openai-processing-ms", f"{elapsed * 1000.0:.3f}")]
        if not req.stream:
            msg = {"role": "assistant", "content": content}
            if reasoning:
                msg["reasoning_content"] = reasoning
            body = {
                "id": cid,
                "object": "chat.completion",
                "created": created,
                "model": self.model_id,
                "choices": [{"index": 0, "message": msg, "finish_reason": "stop", "logprobs": None}],
                "usage": usage,
            }
            return self._json(start_response, 200, body, headers)
        start_response(
            "200 OK", [("Content-Type", "text/event-stream"), ("Cache-Control", "no-cache"), *headers]
        )
        return self._sse(cid, created, content, reasoning, usage if req.include_usage else None)

    def _sse(
        self, cid: str, created: int, content: str, reasoning: str, usage: dict[str, int] | None
    ) -> Iterator[bytes]:
        def event(delta: dict[str, Any], finish: str | None = None) -> bytes:
            chunk = {
                "id": cid,
                "object": "chat.completion.chunk",
                "created": created,
                "model": self.model_id,
                "choices": [{"index": 0, "delta": delta, "finish_reason": finish, "logprobs": None}],
            }
            return f"data: {json.dumps(chunk)}\n\n".encode()

        yield event({"role": "assistant", "content": ""})
        for piece in _pieces(reasoning):
            yield event({"reasoning_content": piece})
        for piece in _pieces(content):
            yield event({"content": piece})
        yield event({}, "stop")
        if usage is not None:
            tail = {
                "id": cid,
                "object": "chat.completion.chunk",
                "created": created,
                "model": self.model_id,
                "choices": [],
                "usage": usage,
            }
            yield f"data: {json.dumps(tail)}\n\n".encode()
        yield b"data: [DONE]\n\n"


def _pieces(text: str, size: int = 160) -> Iterator[str]:
    for i in range(0, len(text), size):
        yield text[i : i + size]
