"""Underwater image enhancement service (issue 5)."""
