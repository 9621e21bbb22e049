"""A tiny real HTTP server that speaks OpenAI chat completions, with scripted answers (test helper).

It answers each POST /v1/chat/completions with the content that `answer(role, body)` returns,
where role is "decision" or "plan" (taken from the request's response_format schema title, else
from the system prompt). It records every request body so a test can check what was sent.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

Answer = Callable[[str, dict[str, Any]], "str | int"]  # the content, or an HTTP error status to answer


def role_of(body: dict[str, Any]) -> str:
    rf = body.get("response_format") or {}
    title = str(((rf.get("json_schema") or {}).get("name")) or "")
    if title in ("decision", "plan"):
        return title
    system = str(body["messages"][0]["content"]).lower()
    return "plan" if "sub-task" in system and "plan" in system else "decision"


def decision_json(
    decision: str = "forward",
    velocity: str = "low",
    sub_task_done: bool = False,
    mission_done: bool = False,
    reasoning: str = "scripted",
    answer: str = "",
) -> str:
    return json.dumps(
        {
            "reasoning": reasoning,
            "decision": decision,
            "velocity": velocity,
            "sub_task_done": sub_task_done,
            "mission_done": mission_done,
            "answer": answer,
        }
    )


def plan_json(*instructions: str, reasoning: str = "scripted plan") -> str:
    return json.dumps(
        {
            "reasoning": reasoning,
            "sub_tasks": [{"instruction": i, "done_when": f"{i} is done"} for i in instructions],
        }
    )


class ChatServer:
    """`with ChatServer(answer) as s:` serves on 127.0.0.1:<free port>; `s.base_url` ends in /v1."""

    def __init__(self, answer: Answer) -> None:
        self.answer = answer
        self.requests: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, fmt: str, *args: Any) -> None:
                pass

            def do_GET(self) -> None:  # noqa: N802 - http.server's naming
                # GET /v1/models: what `uvla mission` probes before it starts anything.
                body = json.dumps(
                    {"object": "list", "data": [{"id": "scripted", "object": "model"}]}
                ).encode()
                self.send_response(200 if self.path.rstrip("/").endswith("/models") else 404)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_POST(self) -> None:  # noqa: N802 - http.server's naming
                n = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(n))
                with outer._lock:
                    outer.requests.append(body)
                content = outer.answer(role_of(body), body)
                if isinstance(content, int):
                    error = json.dumps(
                        {"error": {"message": "scripted failure", "type": "server_error"}}
                    ).encode()
                    self.send_response(content)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(error)))
                    self.end_headers()
                    self.wfile.write(error)
                    return
                reply = json.dumps(
                    {
                        "id": "chatcmpl-test",
                        "object": "chat.completion",
                        "model": "scripted",
                        "choices": [
                            {
                                "index": 0,
                                "message": {"role": "assistant", "content": content},
                                "finish_reason": "stop",
                            }
                        ],
                        "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15},
                    }
                ).encode()
                self.send_response(200)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(reply)))
                self.end_headers()
                self.wfile.write(reply)

        self._server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._server.daemon_threads = True
        self.port = int(self._server.server_address[1])
        self.base_url = f"http://127.0.0.1:{self.port}/v1"
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True, name="chat-server")

    def __enter__(self) -> ChatServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.shutdown()
        self._server.server_close()
        self._thread.join(5)

    def count(self, role: str) -> int:
        with self._lock:
            return sum(1 for b in self.requests if role_of(b) == role)
