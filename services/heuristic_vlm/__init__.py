"""Embedded rule-based model server: a vision policy behind an OpenAI-compatible chat API."""
