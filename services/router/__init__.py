"""Zenoh router: a Python session in router mode (verified to route pub/sub, queries, liveliness)."""
