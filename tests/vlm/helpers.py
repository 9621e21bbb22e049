"""Helpers for the VLM tests: scripted WSGI servers and synthetic camera frames."""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

MISSION = "Go to the farthest pillar while avoiding the middle one."


def synthetic_view(pillars: list[tuple[int, int, int]], w: int = 320, h: int = 240) -> bytes:
    """A JPEG of blue-green water with yellow vertical bands (x0, x1, brightness 0..255)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = (105, 115, 75)  # BGR: murky blue-green water
    for x0, x1, v in pillars:
        img[:, x0:x1] = (60, int(0.85 * v), v)
    rng = np.random.default_rng(0)
    noisy = np.clip(img.astype(np.int16) + rng.integers(-4, 5, img.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", noisy)
    assert ok
    return buf.tobytes()


class Scripted:
    """A WSGI app answering chat requests from a script; records each request (headers and body).

    A script entry is (status, content) for a chat completion with that content (status 200), or an
    error body (status != 200), or a callable(environ) -> (status, headers, body bytes).
    """

    def __init__(self, script: list[Any], then: Callable[..., Any] | None = None) -> None:
        self.script = list(script)
        self.then = then
        self.requests: list[dict[str, Any]] = []
        self.headers: list[dict[str, str]] = []
        self._lock = threading.Lock()

    def __call__(self, environ: dict[str, Any], start_response: Callable[..., Any]) -> list[bytes]:
        n = int(environ.get("CONTENT_LENGTH") or 0)
        raw = environ["wsgi.input"].read(n) if n else b""
        with self._lock:
            self.requests.append(json.loads(raw) if raw else {})
            self.headers.append({k[5:].lower(): v for k, v in environ.items() if k.startswith("HTTP_")})
            item = self.script.pop(0) if self.script else None
        if item is None:
            assert self.then is not None, "script exhausted"
            environ["wsgi.input"] = _Body(raw)
            return self.then(environ, start_response)  # type: ignore[no-any-return]
        if callable(item):
            status, headers, body = item(environ)
        else:
            status, content = item
            if status == 200:
                body = json.dumps(
                    {
                        "id": "x",
                        "object": "chat.completion",
                        "model": "scripted",
                        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}}],
                        "usage": {"prompt_tokens": 10, "completion_tokens": 5},
                    }
                ).encode()
            else:
                body = json.dumps({"error": {"message": content}}).encode()
            headers = [("Content-Type", "application/json")]
        start_response(f"{status} X", [*headers, ("Content-Length", str(len(body)))])
        return [body]


class _Body:
    def __init__(self, raw: bytes) -> None:
        self.raw = raw

    def read(self, n: int = -1) -> bytes:
        out, self.raw = self.raw, b""
        return out


DECISION_JSON = json.dumps(
    {
        "reasoning": "a pillar ahead",
        "decision": "forward",
        "velocity": "low",
        "sub_task_done": False,
        "mission_done": False,
    }
)
