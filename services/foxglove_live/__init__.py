"""Foxglove live view: the recording's channels served live over the Foxglove WebSocket protocol."""
