"""How to reach one OpenAI-compatible chat-completions endpoint (vLLM, DashScope, llama.cpp, ...).

A service nests a `VlmConfig` in its own config (`[cerebellum.vlm]`, `[brain_gateway.vlm]`).
The API key is never a config value: `api_key_env` / `api_key_file` name where it is, and
`shared.config.read_secret` reads it when the client is built.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from shared.config import ConfigError

Toggle = Literal["auto", "on", "off"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class VlmConfig:
    base_url: str = "http://127.0.0.1:8100/v1"  # up to and including /v1
    model: str = "uvla-heuristic"
    # The variable that holds the key; '' (the default): no key, so none goes as a Bearer token to a
    # server that did not ask for one (the embedded model server is plain HTTP).
    api_key_env: str = ""
    api_key_file: str = ""  # else a file that holds it
    timeout_s: float = 60.0  # read/write timeout of one attempt
    connect_timeout_s: float = 3.0
    retries: int = 2  # extra attempts on timeouts, refused connections, 429 and 5xx
    backoff_s: float = 0.25  # first backoff; doubles each retry
    max_tokens: int = 1024
    temperature: float = 0.0
    # auto: send response_format (JSON schema) and drop it for good if the server rejects it.
    structured_output: Toggle = "auto"
    # auto: plain replies, switch to SSE for good if the server says it only streams (QVQ-Max).
    stream: Toggle = "auto"
    image_max_side_px: int = 640  # larger JPEGs are downscaled before upload; 0 = never

    def __post_init__(self) -> None:
        if not self.base_url.startswith(("http://", "https://")):
            raise ConfigError(f"vlm.base_url: expected http(s)://..., got {self.base_url!r}")
        if not self.model:
            raise ConfigError("vlm.model: must not be empty")
        for name in ("timeout_s", "connect_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"vlm.{name}: must be > 0")
        if self.retries < 0 or self.retries > 10:
            raise ConfigError("vlm.retries: must be in 0..10")
        if self.backoff_s < 0:
            raise ConfigError("vlm.backoff_s: must be >= 0")
        if self.max_tokens < 1:
            raise ConfigError("vlm.max_tokens: must be >= 1")
        if not 0.0 <= self.temperature <= 2.0:
            raise ConfigError("vlm.temperature: must be in [0, 2]")
        if self.image_max_side_px < 0:
            raise ConfigError("vlm.image_max_side_px: must be >= 0")
