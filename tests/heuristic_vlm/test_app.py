"""The embedded server's HTTP API: routes, errors, streaming, faults, and the official openai SDK."""

from __future__ import annotations

import base64
import json
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import openai
import pytest

from bench.bombs import jpeg_bomb, png_bomb
from services.heuristic_vlm.app import IMAGES_REJECTED, App, Faults
from services.heuristic_vlm.service import HttpServer
from shared.vlm.brains import CAMERA_ONLY
from shared.vlm.prompts import render
from shared.vlm.replies import DECISION_SCHEMA, parse_decision, parse_plan
from tests.vlm.helpers import MISSION, synthetic_view


@pytest.fixture
def server() -> Iterator[Callable[..., HttpServer]]:
    started: list[HttpServer] = []

    def start(**faults: Any) -> HttpServer:
        s = HttpServer(App(faults=Faults(**faults)), "127.0.0.1", 0)
        started.append(s)
        return s

    yield start
    for s in started:
        s.close()


def executor_messages(image: bytes) -> list[dict[str, Any]]:
    user = render(
        "executor_user",
        mission=MISSION,
        plan="(no plan)",
        number=1,
        count=1,
        sub_task=MISSION,
        done_when="there",
        history="(none yet)",
        state="depth 1.5 m",
        last="(none yet)",
        images=CAMERA_ONLY,
    )
    url = "data:image/jpeg;base64," + base64.b64encode(image).decode()
    return [
        {"role": "system", "content": render("executor_system")},
        {
            "role": "user",
            "content": [{"type": "text", "text": user}, {"type": "image_url", "image_url": {"url": url}}],
        },
    ]


def test_openai_sdk_plain_and_streamed(server: Callable[..., HttpServer]) -> None:
    s = server()
    with openai.OpenAI(base_url=s.base_url, api_key="unused", max_retries=0) as client:
        models = client.models.list()
        assert [m.id for m in models.data] == ["uvla-heuristic"]
        img = synthetic_view([(140, 180, 220)])
        r = client.chat.completions.create(
            model="uvla-heuristic",
            messages=executor_messages(img),  # type: ignore[arg-type]
            response_format={
                "type": "json_schema",
                "json_schema": {"name": "decision", "schema": DECISION_SCHEMA},
            },
        )
        assert r.choices[0].finish_reason == "stop" and r.usage is not None and r.usage.prompt_tokens > 256
        d = parse_decision(r.choices[0].message.content or "")
        stream = client.chat.completions.create(
            model="uvla-heuristic",
            messages=executor_messages(img),
            stream=True,  # type: ignore[arg-type]
            stream_options={"include_usage": True},
        )
        content, reasoning, usage = [], [], None
        for chunk in stream:
            if chunk.usage:
                usage = chunk.usage
            for ch in chunk.choices:
                content.append(ch.delta.content or "")
                reasoning.append(getattr(ch.delta, "reasoning_content", None) or "")
        assert parse_decision("".join(content)) == d
        assert "".join(reasoning) == d.reasoning and usage is not None
        plan = client.chat.completions.create(
            model="uvla-heuristic",
            messages=[
                {"role": "system", "content": render("planner_system")},
                {
                    "role": "user",
                    "content": render("planner_user", mission=MISSION, progress="", snapshot_note=""),
                },
            ],
        )
        assert len(parse_plan(plan.choices[0].message.content or "").sub_tasks) == 3
        with pytest.raises(openai.NotFoundError):
            client.chat.completions.create(model="gpt-4o", messages=[{"role": "user", "content": "hi"}])


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "fragment"),
    [
        ("GET", "/health", None, 200, '"ok"'),
        ("GET", "/nope", None, 404, "no route"),
        ("GET", "/v1/chat/completions", None, 405, "POST"),
        ("POST", "/v1/chat/completions", b"{not json", 400, "not valid JSON"),
        ("POST", "/v1/chat/completions", b"[]", 400, "JSON object"),
        ("POST", "/v1/chat/completions", json.dumps({"model": "uvla-heuristic"}).encode(), 400, "messages"),
        (
            "POST",
            "/v1/chat/completions",
            json.dumps(
                {
                    "model": "uvla-heuristic",
                    "messages": [
                        {
                            "role": "user",
                            "content": [
                                {"type": "image_url", "image_url": {"url": "http://example.com/a.jpg"}}
                            ],
                        }
                    ],
                }
            ).encode(),
            400,
            "data URLs",
        ),
        (
            "POST",
            "/v1/chat/completions",
            json.dumps(
                {
                    "model": "uvla-heuristic",
                    "messages": [
                        {
                            "role": "user",
                            "content": [
                                {"type": "image_url", "image_url": {"url": "data:image/jpeg;base64,!!!"}}
                            ],
                        }
                    ],
                }
            ).encode(),
            400,
            "base64",
        ),
        (
            "POST",
            "/v1/chat/completions",
            json.dumps({"model": "uvla-heuristic", "messages": [{"role": "robot", "content": "x"}]}).encode(),
            400,
            "role",
        ),
        (
            "POST",
            "/v1/chat/completions",
            json.dumps(
                {"model": "uvla-heuristic", "stream": "yes", "messages": [{"role": "user", "content": "x"}]}
            ).encode(),
            400,
            "stream",
        ),
    ],
)
def test_routes_and_bad_requests(
    server: Callable[..., HttpServer], method: str, path: str, body: bytes | None, status: int, fragment: str
) -> None:
    s = server()
    r = httpx.request(method, f"http://127.0.0.1:{s.port}{path}", content=body, timeout=5)
    assert r.status_code == status and fragment in r.text


def test_what_openai_rejects_is_rejected_with_openais_error_shape(server: Callable[..., HttpServer]) -> None:
    """Through the official SDK: each of these is a 400 (BadRequestError), never a made-up answer."""
    s = server()
    img = synthetic_view([(140, 180, 220)])
    text_only = [
        m if m["role"] == "system" else {"role": "user", "content": m["content"][0]["text"]}
        for m in executor_messages(img)
    ]
    bad: list[tuple[str, dict[str, Any], str]] = [
        ("executor request with no image", {"messages": text_only}, "no image_url"),
        ("undecodable image", {"messages": executor_messages(b"\xff\xd8 broken jpeg")}, "does not decode"),
        ("n > 1", {"messages": executor_messages(img), "n": 2}, "n must be 1"),
        (
            "unknown response_format",
            {"messages": executor_messages(img), "response_format": {"type": "xml"}},
            "Supported values",
        ),
        (
            "json_schema without a name",
            {
                "messages": executor_messages(img),
                "response_format": {"type": "json_schema", "json_schema": {}},
            },
            "json_schema.name",
        ),
    ]
    with openai.OpenAI(base_url=s.base_url, api_key="unused", max_retries=0) as client:
        for what, kwargs, fragment in bad:
            with pytest.raises(openai.BadRequestError) as e:
                client.chat.completions.create(model="uvla-heuristic", **kwargs)
            assert e.value.status_code == 400 and fragment in e.value.message, (what, e.value.message)
            err = e.value.body
            assert isinstance(err, dict) and set(err) == {"message", "type", "param", "code"}, (what, err)
            assert err["type"] == "invalid_request_error" and isinstance(err["code"], str), (what, err)
        # The same requests done right are answered.
        ok = client.chat.completions.create(
            model="uvla-heuristic",
            messages=executor_messages(img),
            n=1,  # type: ignore[arg-type]
            response_format={"type": "json_object"},
        )
        assert parse_decision(ok.choices[0].message.content or "").reasoning


def test_an_empty_body_is_a_bad_request_not_an_unknown_model(server: Callable[..., HttpServer]) -> None:
    s = server()
    r = httpx.post(s.base_url + "/chat/completions", json={}, timeout=5)
    assert r.status_code == 400
    assert r.json()["error"] == {
        "message": "you must provide a model parameter",
        "type": "invalid_request_error",
        "param": "model",
        "code": "missing_required_parameter",
    }
    r = httpx.post(s.base_url + "/chat/completions", json={"model": "gpt-4o", "messages": []}, timeout=5)
    assert r.status_code == 404 and r.json()["error"]["code"] == "model_not_found"


def test_models_retrieve_and_the_model_says_it_is_rule_based(server: Callable[..., HttpServer]) -> None:
    s = server()
    with openai.OpenAI(base_url=s.base_url, api_key="unused", max_retries=0) as client:
        listed = client.models.list().data
        model = client.models.retrieve("uvla-heuristic")
        assert model.id == "uvla-heuristic" and model.object == "model" and model.owned_by == "uvla"
        assert model.model_dump() == listed[0].model_dump()
        extra = model.model_dump()
        assert extra["rule_based"] is True and "rule-based" in extra["description"]
        with pytest.raises(openai.NotFoundError):
            client.models.retrieve("gpt-4o")


@pytest.mark.parametrize("bomb", [png_bomb, jpeg_bomb])
def test_a_decompression_bomb_is_refused_undecoded_and_counted(
    server: Callable[..., HttpServer], bomb: Callable[[], bytes]
) -> None:
    s = server()
    before = IMAGES_REJECTED.labels("too_large")._value.get()
    url = s.base_url + "/chat/completions"
    r = httpx.post(url, json={"model": "uvla-heuristic", "messages": executor_messages(bomb())}, timeout=10)
    assert r.status_code == 400 and "too_large" in r.json()["error"]["message"]
    assert IMAGES_REJECTED.labels("too_large")._value.get() == before + 1
    good = executor_messages(synthetic_view([]))
    r = httpx.post(url, json={"model": "uvla-heuristic", "messages": good}, timeout=10)
    assert r.status_code == 200  # still serving


def test_fault_injection_is_seeded(server: Callable[..., HttpServer]) -> None:
    def statuses(seed: int) -> list[int]:
        s = server(fail_rate=0.5, error_status=503, seed=seed)
        body = {"model": "uvla-heuristic", "messages": [{"role": "user", "content": "hi"}]}
        return [
            httpx.post(s.base_url + "/chat/completions", json=body, timeout=5).status_code for _ in range(12)
        ]

    a, b = statuses(7), statuses(7)
    assert a == b and set(a) == {200, 503}


def test_garbage_replies_are_malformed(server: Callable[..., HttpServer]) -> None:
    s = server(garbage_rate=1.0, seed=1)
    from shared.vlm.replies import BadReply

    bad = 0
    for _ in range(6):
        r = httpx.post(
            s.base_url + "/chat/completions",
            json={"model": "uvla-heuristic", "messages": executor_messages(synthetic_view([]))},
            timeout=5,
        )
        try:
            parse_decision(r.json()["choices"][0]["message"]["content"])
        except BadReply:
            bad += 1
    assert bad == 6
