"""The VLM client against the embedded model server (in-process and over real HTTP) and scripted servers."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from prometheus_client import REGISTRY

from services.heuristic_vlm.app import App, Faults
from services.heuristic_vlm.service import HttpServer
from shared.config import redacted
from shared.messages import SubTask
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient, VlmError, prepare_image
from shared.vlm.config import VlmConfig
from shared.vlm.replies import DECISION_SCHEMA, BadReply
from tests.support import free_port
from tests.vlm.helpers import DECISION_JSON, MISSION, Scripted, synthetic_view

Server = Callable[[Any], HttpServer]
NO_SLEEP: Callable[[float], None] = lambda s: None  # noqa: E731 - backoff without waiting in tests


def metric(name: str, **labels: str) -> float:
    return REGISTRY.get_sample_value(name, labels) or 0.0


def client_for(server: HttpServer, **kw: Any) -> VlmClient:
    return VlmClient(VlmConfig(base_url=server.base_url, **kw), env={}, sleep=NO_SLEEP)


def test_decision_in_process_and_over_http(http_server: Server) -> None:
    img = synthetic_view([(140, 180, 220)])
    results = []
    for c in (
        VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=App()), env={}),
        client_for(http_server(App())),
    ):
        with c:
            reply, res = Executor(c).decide(MISSION, None, 0, [], [], "depth 1.5 m", img)
        assert reply.decision in ("forward", "backward", "left", "right", "hold")
        assert "pillar" in reply.reasoning
        assert res.model == "uvla-heuristic" and res.prompt_tokens > 256 and res.completion_tokens > 0
        assert res.retries == 0 and res.latency_s > 0 and res.server_s > 0
        results.append((reply.decision, reply.velocity, reply.reasoning))
    assert results[0] == results[1]  # same image and text, same answer, whichever transport


def test_request_carries_image_and_schema() -> None:
    app = Scripted([(200, DECISION_JSON)])
    with VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=app), env={}) as c:
        c.chat("sys", "user", [synthetic_view([])], DECISION_SCHEMA)
    body = app.requests[0]
    assert body["model"] == "uvla-heuristic" and body["max_tokens"] == 1024 and body["temperature"] == 0.0
    system, user = body["messages"]
    assert system == {"role": "system", "content": "sys"}
    assert user["content"][0] == {"type": "text", "text": "user"}
    assert user["content"][1]["image_url"]["url"].startswith("data:image/jpeg;base64,/9j/")
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"] == DECISION_SCHEMA
    assert "stream" not in body


def test_plan_over_http_with_snapshot(http_server: Server) -> None:
    snap = synthetic_view([(40, 100, 230), (150, 175, 150)])
    with client_for(http_server(App())) as c:
        plan, res = Planner(c).plan(MISSION, snap, "")
    assert len(plan.sub_tasks) == 3 and plan.refusal == ""
    assert "middle" in plan.sub_tasks[1].instruction and "farthest" in plan.sub_tasks[2].instruction
    assert "2 pillar(s)" in plan.reasoning
    assert res.reasoning  # chain-of-thought also sent apart, as reasoning_content


def test_planner_refuses_unknown_missions(http_server: Server) -> None:
    with client_for(http_server(App())) as c:
        plan, _ = Planner(c).plan("Sing the national anthem.", b"", "")
    assert plan.sub_tasks == () and "Cannot plan" in plan.refusal


def test_streaming_collects_reasoning_and_answer(http_server: Server) -> None:
    before = metric("uvla_vlm_tokens_total", kind="completion")
    with client_for(http_server(App()), stream="on") as c:
        reply, res = Executor(c).decide(MISSION, None, 0, [], [], "", synthetic_view([(140, 180, 220)]))
    assert c.streaming_active
    assert res.reasoning and res.reasoning == reply.reasoning  # reasoning_content deltas joined
    assert res.completion_tokens > 0  # usage from the last chunk
    assert metric("uvla_vlm_tokens_total", kind="completion") - before == res.completion_tokens


def test_stream_auto_switches_for_stream_only_server(http_server: Server) -> None:
    server = http_server(App(faults=Faults(stream_only=True)))
    with client_for(server) as c:
        assert not c.streaming_active
        r1 = c.chat("plain chat", "hello")
        r2 = c.chat("plain chat", "hello again")
        assert c.streaming_active and r1.content and r2.content
    with client_for(server, stream="off") as c, pytest.raises(VlmError) as e:
        c.chat("plain chat", "hello")
    assert e.value.kind == "http" and e.value.status == 400


def test_structured_output_fallback(http_server: Server) -> None:
    server = http_server(App(faults=Faults(reject_response_format=True)))
    with client_for(server) as c:
        reply, _ = Executor(c).decide(MISSION, None, 0, [], [], "", synthetic_view([]))
        assert not c.structured_output_active  # remembered
        Executor(c).decide(MISSION, None, 0, [], [], "", synthetic_view([]))
    assert reply.decision in ("left", "right")  # nothing in view: it searches
    with client_for(server, structured_output="on") as c, pytest.raises(VlmError) as e:
        c.chat("s", "u", (), DECISION_SCHEMA)
    assert e.value.kind == "http" and "response_format" in e.value.detail
    with client_for(server, structured_output="off") as c:
        assert c.chat("s", "u", (), DECISION_SCHEMA).content  # never sent, never rejected


def test_retries_on_500_then_success(http_server: Server) -> None:
    app = Scripted([(500, "boom"), (503, "busy"), (429, "slow down")], then=App())
    retries0 = metric("uvla_vlm_retries_total")
    with client_for(http_server(app), retries=3) as c:
        res = c.chat("plain chat", "hi")
    assert res.retries == 3 and len(app.requests) == 4
    assert metric("uvla_vlm_retries_total") - retries0 == 3


def test_persistent_500_fails_after_retries(http_server: Server) -> None:
    failures0 = metric("uvla_vlm_failures_total", kind="http")
    server = http_server(App(faults=Faults(fail_rate=1.0, error_status=500)))
    with client_for(server, retries=2) as c, pytest.raises(VlmError) as e:
        c.chat("plain chat", "hi")
    assert e.value.kind == "http" and e.value.status == 500 and "injected failure" in e.value.detail
    assert metric("uvla_vlm_failures_total", kind="http") - failures0 == 1
    # What a person reads (the cerebellum's outage reason): the status and the endpoint, not the body.
    assert e.value.endpoint == c.cfg.base_url and e.value.summary == f"HTTP 500 from {c.cfg.base_url}"


def test_failure_summaries_name_the_endpoint() -> None:
    url = f"http://127.0.0.1:{free_port()}/v1"
    with (
        VlmClient(VlmConfig(base_url=url, retries=0, connect_timeout_s=1.0), env={}) as c,
        pytest.raises(VlmError) as e,
    ):
        c.chat("plain chat", "hi")
    assert e.value.kind == "connect" and e.value.summary == f"no connection to {url}"
    assert (
        VlmError("timeout", "ReadTimeout after 1.0 s", endpoint=url).summary
        == f"ReadTimeout after 1.0 s from {url}"
    )


def test_client_error_is_not_retried(http_server: Server) -> None:
    app = Scripted([(400, "bad things")])
    with client_for(http_server(app), retries=3) as c, pytest.raises(VlmError) as e:
        c.chat("s", "u")
    assert e.value.status == 400 and len(app.requests) == 1


def test_timeout(http_server: Server) -> None:
    server = http_server(App(faults=Faults(delay_s=0.6)))
    failures0 = metric("uvla_vlm_failures_total", kind="timeout")
    with client_for(server, timeout_s=0.15, retries=1) as c, pytest.raises(VlmError) as e:
        c.chat("plain chat", "hi")
    assert e.value.kind == "timeout"
    assert metric("uvla_vlm_failures_total", kind="timeout") - failures0 == 1


def test_connection_refused() -> None:
    cfg = VlmConfig(base_url=f"http://127.0.0.1:{free_port()}/v1", retries=2, connect_timeout_s=0.5)
    failures0 = metric("uvla_vlm_failures_total", kind="connect")
    retries0 = metric("uvla_vlm_retries_total")
    with VlmClient(cfg, env={}, sleep=NO_SLEEP) as c, pytest.raises(VlmError) as e:
        c.chat("s", "u")
    assert e.value.kind == "connect"
    assert metric("uvla_vlm_failures_total", kind="connect") - failures0 == 1
    assert metric("uvla_vlm_retries_total") - retries0 == 2


@pytest.mark.parametrize(
    "body",
    [b"<html>proxy error</html>", b'{"choices": []}', b'{"choices": [{"message": {"content": ""}}]}', b"[]"],
)
def test_not_a_chat_completion(body: bytes) -> None:
    app = Scripted([lambda env: (200, [("Content-Type", "application/json")], body)])
    with (
        VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=app), env={}) as c,
        pytest.raises(VlmError) as e,
    ):
        c.chat("s", "u")
    assert e.value.kind == "bad_reply"


@pytest.mark.parametrize(
    ("events", "kind"),
    [
        (b'data: {"choices": [{"delta": {"content": "{\\"a\\""}}]}\n\n', "stream"),  # cut before the end
        (b"data: {not json}\n\n", "stream"),
        (b'data: {"error": {"message": "overloaded"}}\n\n', "stream"),
        (b'data: {"choices": [{"delta": {}, "finish_reason": "stop"}]}\n\ndata: [DONE]\n\n', "bad_reply"),
    ],
)
def test_broken_streams(events: bytes, kind: str) -> None:
    app = Scripted([lambda env: (200, [("Content-Type", "text/event-stream")], events)] * 3)
    cfg = VlmConfig(stream="on", retries=2)
    with (
        VlmClient(cfg, transport=httpx.WSGITransport(app=app), env={}, sleep=NO_SLEEP) as c,
        pytest.raises(VlmError) as e,
    ):
        c.chat("s", "u")
    assert e.value.kind == kind


def test_stream_with_reasoning_and_usage_dashscope_style() -> None:
    chunks = [
        {"choices": [{"delta": {"reasoning_content": "The pillar "}}]},
        {"choices": [{"delta": {"reasoning_content": "is ahead."}}]},
        {"choices": [{"delta": {"content": DECISION_JSON[:20]}}]},
        {"choices": [{"delta": {"content": DECISION_JSON[20:]}, "finish_reason": "stop"}]},
        {"choices": [], "usage": {"prompt_tokens": 1200, "completion_tokens": 340}},
    ]
    events = (
        b"".join(f"data: {json.dumps(ch)}\n\n".encode() for ch in chunks)
        + b": keep-alive\n\ndata: [DONE]\n\n"
    )
    app = Scripted([lambda env: (200, [("Content-Type", "text/event-stream")], events)])
    with VlmClient(
        VlmConfig(stream="on", model="qvq-max"), transport=httpx.WSGITransport(app=app), env={}
    ) as c:
        res = c.chat("s", "u")
    assert res.reasoning == "The pillar is ahead." and res.content == DECISION_JSON
    assert (res.prompt_tokens, res.completion_tokens) == (1200, 340)
    assert app.requests[0]["stream"] is True and app.requests[0]["stream_options"] == {"include_usage": True}


def test_repair_retry_feeds_the_error_back() -> None:
    app = Scripted([(200, "I would go forward."), (200, "```json\n" + DECISION_JSON + "\n```")])
    bad0 = metric("uvla_vlm_bad_replies_total", role="executor_dbm", kind="no_json")
    with VlmClient(VlmConfig(), transport=httpx.WSGITransport(app=app), env={}) as c:
        reply, res = Executor(c).decide(
            MISSION, SubTask(instruction="go", done_when="there"), 0, [], [], "", b""
        )
    assert reply.decision == "forward" and res.retries == 1
    assert res.prompt_tokens == 20  # both calls counted
    second_user = app.requests[1]["messages"][1]["content"]
    assert "could not be used: no_json" in second_user and "I would go forward." in second_user
    assert metric("uvla_vlm_bad_replies_total", role="executor_dbm", kind="no_json") - bad0 == 1


def test_second_bad_reply_raises_for_the_callers_fallback(http_server: Server) -> None:
    server = http_server(App(faults=Faults(garbage_rate=1.0, seed=3)))
    with client_for(server) as c:
        ex = Executor(c)
        with pytest.raises(BadReply) as e:
            ex.decide(MISSION, None, 0, [], [], "", synthetic_view([]))
    assert e.value.kind in ("no_json", "invalid_json", "schema")
    with client_for(server) as c, pytest.raises(BadReply):
        Planner(c).plan(MISSION, b"", "")


def test_api_key_from_env_and_file_never_leaks(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    sentinel = "sk-SENTINEL-8c2f61d0"
    echo = Scripted(
        [
            lambda env: (
                500,
                [("Content-Type", "application/json")],
                f'{{"error": "bad key {env.get("HTTP_AUTHORIZATION")}"}}'.encode(),
            )
        ]
        * 2
    )
    cfg = VlmConfig(retries=1, api_key_env="UVLA_VLM_API_KEY")
    caplog.set_level(logging.DEBUG)
    with VlmClient(
        cfg, transport=httpx.WSGITransport(app=echo), env={"UVLA_VLM_API_KEY": sentinel}, sleep=NO_SLEEP
    ) as c:
        with pytest.raises(VlmError) as e:
            c.chat("s", "u")
    assert echo.headers[0]["authorization"] == f"Bearer {sentinel}"
    assert sentinel not in str(e.value) and sentinel not in e.value.detail and "***" in e.value.detail
    assert sentinel not in caplog.text
    assert sentinel not in json.dumps(redacted(cfg))
    key_file = tmp_path / "key"
    key_file.write_text(sentinel + "\n")
    ok = Scripted([(200, DECISION_JSON)])
    with VlmClient(
        VlmConfig(api_key_env="", api_key_file=str(key_file)), transport=httpx.WSGITransport(app=ok), env={}
    ) as c:
        c.chat("s", "u")
    assert ok.headers[0]["authorization"] == f"Bearer {sentinel}"
    none = Scripted([(200, DECISION_JSON)])
    with VlmClient(
        VlmConfig(), transport=httpx.WSGITransport(app=none), env={"UVLA_VLM_API_KEY": sentinel}
    ) as c:
        c.chat("s", "u")
    assert "authorization" not in none.headers[0]  # no key unless the config names one


def test_large_images_are_downscaled() -> None:
    big = cv2.imencode(".jpg", np.full((960, 1280, 3), 90, np.uint8))[1].tobytes()
    url = prepare_image(big, 640)
    import base64

    img = cv2.imdecode(np.frombuffer(base64.b64decode(url.split(",", 1)[1]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (480, 640)
    small = synthetic_view([])
    assert prepare_image(small, 640) == "data:image/jpeg;base64," + base64.b64encode(small).decode()
    assert prepare_image(big, 0).endswith(base64.b64encode(big).decode()[-20:])


def test_config_validation() -> None:
    from shared.config import ConfigError

    for bad in (
        {"base_url": "ftp://x"},
        {"timeout_s": 0.0},
        {"retries": -1},
        {"temperature": 3.0},
        {"model": ""},
    ):
        with pytest.raises(ConfigError):
            VlmConfig(**bad)  # type: ignore[arg-type]
