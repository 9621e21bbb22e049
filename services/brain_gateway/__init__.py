"""The cloud-brain gateway: shore-side planner behind the link."""
