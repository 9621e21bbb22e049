"""Configuration of the Foxglove live view."""

from __future__ import annotations

import dataclasses

from shared.config import ConfigError, ServiceConfig
from shared.foxglove_view import FoxgloveViewConfig


@dataclasses.dataclass(frozen=True, kw_only=True)
class FoxgloveLiveConfig(ServiceConfig):
    host: str = (
        "127.0.0.1"  # 0.0.0.0 to let Foxglove on another machine connect (no auth: a trusted network only)
    )
    port: int = 8765  # Foxglove's default; 0 picks a free port (logged)
    server_name: str = "UnderwaterVLA"
    queue_depth: int = (
        20_000  # messages received but not yet served; beyond, the oldest are dropped (counted)
    )
    message_backlog: int = (
        1024  # per client: the oldest data message is dropped when a slow client falls behind
    )
    foxglove: FoxgloveViewConfig = dataclasses.field(default_factory=FoxgloveViewConfig)

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise ConfigError("port: must be in [0, 65535]")
        if self.queue_depth < 1 or self.message_backlog < 1:
            raise ConfigError("queue_depth, message_backlog: must be >= 1")
