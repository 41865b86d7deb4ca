"""The README's parameter tables say what the three nodes declare: name, default, range and when a set applies."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from rclpy.parameter import Parameter

from nwm_ros import follower, node, sim

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def section(start: str, end: str) -> str:
    return README[README.index(start): README.index(end)]


def cell(value) -> str:
    if isinstance(value, Parameter.Type):
        return "unset"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    return f"`'{value}'`" if isinstance(value, str) else f"`{value}`"


def numeric_range(descriptor) -> str | None:
    if descriptor.integer_range:
        bounds = descriptor.integer_range[0]
        return f"{bounds.from_value}..{bounds.to_value}"
    if descriptor.floating_point_range:
        bounds = descriptor.floating_point_range[0]
        return f"{bounds.from_value:g}..{bounds.to_value:g}"
    return None  # a string's choices, written by hand


@pytest.mark.parametrize("parameters, text, configure_time", [
    (node.PARAMETERS, section("**Parameters.**", "`config/nwm_node.yaml` (installed"), node.CONFIGURE_TIME),
    (sim.PARAMETERS, section("`nwm_sim`:\n", "`nwm_follower` (the topic"), set()),
    (follower.PARAMETERS, section("`nwm_follower` (the topic", "## Command line"), set()),
], ids=["nwm_node", "nwm_sim", "nwm_follower"])
def test_every_declared_parameter_has_its_row(parameters, text, configure_time):
    rows = {m.group(1): [c.strip() for c in m.group(0).split("|")[1:]]
            for m in re.finditer(r"^\| `(\w+)` \|.*$", text, re.MULTILINE)}
    assert rows.keys() == parameters.keys()
    for name, (default, descriptor) in parameters.items():
        _, written_default, written_range, when = rows[name][:4]
        assert written_default == cell(default), name
        assert numeric_range(descriptor) in (None, written_range), name
        assert when == ("read-only" if descriptor.read_only else
                        "configure" if name in configure_time else "at once"), name
