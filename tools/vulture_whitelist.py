"""Names `make lint`'s vulture cannot see used (read by vulture, never imported or run)."""
# ruff: noqa

exc  # the `exc` argument of __exit__ methods: the context-manager protocol's signature
mtime_ns  # tools/service_readme.py: part of a functools.cache key, never read in the body
