"""OpenAI-compatible chat-completions client for both brains (vLLM, DashScope QVQ-Max, llama.cpp, ...).

One call = one system prompt, one user prompt and optional JPEG images (base64 data URLs), sent as
`POST {base_url}/chat/completions` over an injected httpx transport. Structured output
(`response_format` with a JSON schema) and SSE streaming are used where the server takes them;
`auto` learns from the server's 400 answer and remembers it. Bounded retries with exponential
backoff on timeouts, refused connections, 429 and 5xx. Errors are `VlmError(kind, detail)`; the
API key never appears in an error, a log line or a metric.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import cv2
import httpx
from prometheus_client import Counter, Histogram

from shared import frames
from shared.config import read_secret
from shared.vlm.config import VlmConfig

log = logging.getLogger("uvla.vlm")

ErrorKind = Literal["timeout", "http", "connect", "bad_reply", "stream"]

REQUEST_SECONDS = Histogram(
    "uvla_vlm_request_seconds",
    "Wall time of one successful chat call, retries included",
    ["model"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0),
)
TOKENS = Counter("uvla_vlm_tokens_total", "Tokens reported by the server", ["kind"])
RETRIES = Counter("uvla_vlm_retries_total", "Chat attempts repeated after a retryable failure")
FAILURES = Counter("uvla_vlm_failures_total", "Chat calls that failed for good, by kind", ["kind"])

_DETAIL_MAX = 300


class VlmError(Exception):
    """A chat call failed: kind is timeout | http | connect | bad_reply | stream."""

    def __init__(
        self, kind: ErrorKind, detail: str, *, status: int = 0, retryable: bool = False, endpoint: str = ""
    ) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind: ErrorKind = kind
        self.detail = detail
        self.status = status
        self.retryable = retryable
        self.endpoint = endpoint  # the base URL called (never a key: keys travel in headers)

    @property
    def summary(self) -> str:
        """One line for a person: what failed, and where ("HTTP 500 from http://127.0.0.1:8100/v1")."""
        where = f" from {self.endpoint}" if self.endpoint else ""
        if self.kind == "http" and self.status:
            return f"HTTP {self.status}{where}"
        if self.kind == "timeout":
            return f"{self.detail.split(' (', 1)[0][:80]}{where}"
        if self.kind == "connect":
            return f"no connection to {self.endpoint or 'the server'}"
        return f"{self.kind.replace('_', ' ')}{where}: {self.detail[:120]}"


@dataclasses.dataclass(frozen=True, kw_only=True)
class ChatResult:
    content: str  # the answer text (what gets parsed)
    reasoning: str  # the chain-of-thought the server sent apart (reasoning_content), '' if none
    latency_s: float  # wall time of the whole call, retries and backoff included
    prompt_tokens: int
    completion_tokens: int
    retries: int
    model: str
    server_s: float = 0.0  # processing time the server reported (openai-processing-ms), 0 if none


def prepare_image(data: bytes, max_side_px: int) -> str:
    """A data URL for one image; JPEGs larger than max_side_px are downscaled first (shared/frames.py
    reads the size from the header; an image over its pixel limit is never decoded here)."""
    if max_side_px > 0 and frames.sniff(data) == "jpeg":
        try:
            w, h = frames.image_size(data)
            if max(w, h) > max_side_px:
                s = max_side_px / max(w, h)
                img = cv2.resize(frames.decode_image(data), None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
                data = frames.encode_jpeg(img, 85)
        except frames.FrameError:
            pass  # undecodable or over the limit: sent as it is, for the server to judge
    return frames.data_url(data)


def _text_of(content: Any) -> str:
    """Message content as text: a string, or the text parts of a list (some servers send parts)."""
    if content is None:
        return ""
    if isinstance(content, str):
        return content
    if isinstance(content, list):
        return "".join(p.get("text", "") for p in content if isinstance(p, dict))
    return str(content)


class VlmClient:
    """Chat completions against one endpoint; `chat()` is thread-safe enough for one caller."""

    def __init__(
        self,
        cfg: VlmConfig,
        transport: httpx.BaseTransport | None = None,
        env: Mapping[str, str] = os.environ,
        *,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self._key = read_secret(cfg.api_key_env, cfg.api_key_file, env)
        headers = {"Authorization": f"Bearer {self._key}"} if self._key else {}
        self._http = httpx.Client(
            transport=transport,
            headers=headers,
            timeout=httpx.Timeout(cfg.timeout_s, connect=cfg.connect_timeout_s),
        )
        self._url = cfg.base_url.rstrip("/") + "/chat/completions"
        self._structured = cfg.structured_output != "off"
        self._stream = cfg.stream == "on"
        self._sleep = sleep

    @property
    def structured_output_active(self) -> bool:
        return self._structured

    @property
    def streaming_active(self) -> bool:
        return self._stream

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> VlmClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _clean(self, text: str) -> str:
        text = text[:_DETAIL_MAX]
        return text.replace(self._key, "***") if self._key else text

    def payload(
        self, system: str, user: str, images: Sequence[bytes], schema: dict[str, Any] | None, stream: bool
    ) -> dict[str, Any]:
        """The request body (public so tests and docs can show exactly what is sent)."""
        if images:
            parts: list[dict[str, Any]] = [{"type": "text", "text": user}]
            for img in images:
                parts.append(
                    {
                        "type": "image_url",
                        "image_url": {"url": prepare_image(img, self.cfg.image_max_side_px)},
                    }
                )
            user_content: Any = parts
        else:
            user_content = user
        body: dict[str, Any] = {
            "model": self.cfg.model,
            "messages": [{"role": "system", "content": system}, {"role": "user", "content": user_content}],
            "max_tokens": self.cfg.max_tokens,
            "temperature": self.cfg.temperature,
        }
        if schema is not None:
            body["response_format"] = {
                "type": "json_schema",
                "json_schema": {"name": str(schema.get("title", "reply")), "schema": schema, "strict": True},
            }
        if stream:
            body["stream"] = True
            body["stream_options"] = {"include_usage": True}
        return body

    def chat(
        self, system: str, user: str, images: Sequence[bytes] = (), schema: dict[str, Any] | None = None
    ) -> ChatResult:
        t0 = time.perf_counter()
        retries = 0
        while True:
            use_schema = schema is not None and self._structured
            use_stream = self._stream
            body = self.payload(system, user, images, schema if use_schema else None, use_stream)
            try:
                content, reasoning, usage, model, server_s = self._attempt(body, use_stream)
                break
            except VlmError as e:
                if e.kind == "http" and e.status in (400, 422):
                    low = e.detail.lower()
                    if (
                        use_schema
                        and self.cfg.structured_output == "auto"
                        and ("response_format" in low or "json_schema" in low or "structured" in low)
                    ):
                        self._structured = False
                        log.warning("server rejects response_format; continuing without structured output")
                        continue
                    if not use_stream and self.cfg.stream == "auto" and "stream" in low:
                        self._stream = True
                        log.warning("server only streams; switching to SSE")
                        continue
                if e.retryable and retries < self.cfg.retries:
                    retries += 1
                    RETRIES.inc()
                    delay = self.cfg.backoff_s * (2 ** (retries - 1))
                    log.info("vlm retry", extra={"kind": e.kind, "retry": retries, "delay_s": delay})
                    self._sleep(delay)
                    continue
                FAILURES.labels(e.kind).inc()
                log.warning("vlm call failed", extra={"kind": e.kind, "detail": e.detail, "retries": retries})
                e.endpoint = self.cfg.base_url
                raise
        latency = time.perf_counter() - t0
        prompt_tokens = int(usage.get("prompt_tokens") or 0) if isinstance(usage, dict) else 0
        completion_tokens = int(usage.get("completion_tokens") or 0) if isinstance(usage, dict) else 0
        model_name = model or self.cfg.model
        REQUEST_SECONDS.labels(self.cfg.model).observe(latency)
        TOKENS.labels("prompt").inc(prompt_tokens)
        TOKENS.labels("completion").inc(completion_tokens)
        return ChatResult(
            content=content,
            reasoning=reasoning,
            latency_s=latency,
            prompt_tokens=prompt_tokens,
            completion_tokens=completion_tokens,
            retries=retries,
            model=model_name,
            server_s=server_s,
        )

    def _attempt(self, body: dict[str, Any], stream: bool) -> tuple[str, str, Any, str, float]:
        try:
            if stream:
                with self._http.stream("POST", self._url, json=body) as r:
                    self._check_status(r, read=True)
                    return self._read_stream(r)
            r = self._http.post(self._url, json=body)
            self._check_status(r, read=False)
            return self._read_plain(r)
        except httpx.TimeoutException as e:
            raise VlmError(
                "timeout", self._clean(f"{type(e).__name__} after {self.cfg.timeout_s} s"), retryable=True
            ) from None
        except httpx.ConnectError as e:
            raise VlmError("connect", self._clean(f"{self.cfg.base_url}: {e}"), retryable=True) from None
        except (httpx.RemoteProtocolError, httpx.ReadError) as e:
            kind: ErrorKind = "stream" if stream else "http"
            raise VlmError(kind, self._clean(f"connection broke: {e}"), retryable=True) from None

    def _check_status(self, r: httpx.Response, *, read: bool) -> None:
        if r.status_code == 200:
            return
        if read:
            r.read()
        status = r.status_code
        raise VlmError(
            "http",
            self._clean(f"HTTP {status}: {r.text}"),
            status=status,
            retryable=status == 429 or status >= 500,
        )

    @staticmethod
    def _server_s(r: httpx.Response) -> float:
        try:
            return float(r.headers.get("openai-processing-ms", "0")) / 1000.0
        except ValueError:
            return 0.0

    def _read_plain(self, r: httpx.Response) -> tuple[str, str, Any, str, float]:
        try:
            data = r.json()
            msg = data["choices"][0]["message"]
        except (ValueError, KeyError, IndexError, TypeError):
            raise VlmError("bad_reply", self._clean(f"not a chat completion: {r.text}")) from None
        if not isinstance(msg, dict):
            raise VlmError("bad_reply", "choices[0].message is not an object")
        content = _text_of(msg.get("content"))
        reasoning = _text_of(msg.get("reasoning_content") or msg.get("reasoning"))
        if not content.strip():
            raise VlmError("bad_reply", "empty content")
        return content, reasoning, data.get("usage") or {}, str(data.get("model") or ""), self._server_s(r)

    def _read_stream(self, r: httpx.Response) -> tuple[str, str, Any, str, float]:
        content: list[str] = []
        reasoning: list[str] = []
        usage: Any = {}
        model = ""
        finished = False
        for line in r.iter_lines():
            line = line.strip()
            if not line or line.startswith(":") or not line.startswith("data:"):
                continue
            data = line[5:].strip()
            if data == "[DONE]":
                finished = True
                break
            try:
                chunk = json.loads(data)
            except ValueError:
                raise VlmError("stream", self._clean(f"undecodable event: {data}"), retryable=True) from None
            if not isinstance(chunk, dict):
                raise VlmError("stream", "event is not an object", retryable=True)
            if "error" in chunk:
                raise VlmError(
                    "stream", self._clean(f"server error in stream: {chunk['error']}"), retryable=True
                )
            model = str(chunk.get("model") or model)
            if chunk.get("usage"):
                usage = chunk["usage"]
            for choice in chunk.get("choices") or []:
                if not isinstance(choice, dict):
                    continue
                delta = choice.get("delta") or {}
                if isinstance(delta, dict):
                    content.append(_text_of(delta.get("content")))
                    reasoning.append(_text_of(delta.get("reasoning_content") or delta.get("reasoning")))
                if choice.get("finish_reason"):
                    finished = True
        if not finished:
            raise VlmError("stream", "stream ended before [DONE] or a finish_reason", retryable=True)
        text = "".join(content)
        if not text.strip():
            raise VlmError("bad_reply", "stream carried no content")
        return text, "".join(reasoning), usage, model, self._server_s(r)
