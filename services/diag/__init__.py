"""Bus diagnostics: an echo service that answers `diag/ping` with `diag/pong`."""
