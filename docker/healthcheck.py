#!/usr/bin/env python3
"""Container health check: the service's own metrics endpoint says it is up.

`uvla-healthcheck SERVICE PORT` exits 0 when http://127.0.0.1:PORT/metrics answers and reports
`uvla_service_up{uvla_service="SERVICE"} 1.0` (set by shared.runtime once the service runs), else 1.
Standard library only, so it works in any image that has a Python.
"""

from __future__ import annotations

import sys
import urllib.error
import urllib.request


def healthy(service: str, port: int, host: str = "127.0.0.1", timeout_s: float = 3.0) -> tuple[bool, str]:
    try:
        with urllib.request.urlopen(f"http://{host}:{port}/metrics", timeout=timeout_s) as r:
            text = r.read().decode("utf-8", "replace")
    except (urllib.error.URLError, OSError) as e:
        return False, f"metrics endpoint unreachable: {e}"
    want = f'uvla_service_up{{uvla_service="{service}"}} 1.0'
    if want in text.splitlines():
        return True, "up"
    return False, f"no '{want}' line in /metrics"


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not argv[1].isdigit():
        print("usage: uvla-healthcheck SERVICE PORT", file=sys.stderr)
        return 2
    ok, why = healthy(argv[0], int(argv[1]))
    print(why)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
