"""Scanning sonar (Ping360 class): simulated from the scenario or a real device through brping."""
