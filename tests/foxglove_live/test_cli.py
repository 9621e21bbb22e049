"""`--foxglove` / `--ros2`: the adapters join the stack without changing what starts before them."""

from __future__ import annotations

from services.cli import with_adapters
from services.launcher.stack import load_stack


def test_adapters_are_added_to_the_stack_and_depend_on_nothing() -> None:
    base = load_stack()
    assert with_adapters(base) is base
    both = with_adapters(base, foxglove=True, ros2=True)
    assert both.names() == [*base.names(), "foxglove_live", "ros2_bridge"]
    added = {s.name: s for s in both.services[len(base.services) :]}
    assert added["foxglove_live"].module == "services.foxglove_live" and added["ros2_bridge"].after == ()
    assert added["foxglove_live"].config_path() is not None and added["foxglove_live"].config_path().exists()  # type: ignore[union-attr]
    assert with_adapters(base.select(only=["sim"]), foxglove=True).names() == ["sim", "foxglove_live"]
    assert len(both.start_order()) == len(base.start_order())  # nothing waits for them
