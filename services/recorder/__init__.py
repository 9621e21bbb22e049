"""Recorder: every message of a mission into an MCAP file, decisions into a JSONL log."""
