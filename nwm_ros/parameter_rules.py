"""One set of parameter rules for a runtime set and for the start-up values, which configure checks.

A runtime set is checked twice: rclpy checks type and range against the descriptor, then the node's
`on_set_parameters` callback applies `ParameterRules.refusal`. Start-up values (`-p`, `--params-file`)
pass neither: rclpy raises during `declare_parameter` for a wrong type or an out-of-range value (a
traceback before the node exists), and the node's callback is not registered yet. `declare_parameters`
declares such a value at its default and keeps one line about it; `startup_refusal` then makes configure
fail with those lines and with what `refusal` says about the start-up values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

KINDS = ((bool, "a bool"), (int, "an integer"), (float, "a double"), (str, "a string"), (list, "an array"))


def kind(value) -> str:
    return next((name for cls, name in KINDS if isinstance(value, cls)), type(value).__name__)


def value_problem(name: str, value, default, descriptor: ParameterDescriptor) -> str:
    """One line on why rclpy refused a start-up `value` for `name`: its type or its range."""
    if kind(value) != kind(default):
        hint = f" (write {float(value)})" if isinstance(value, int) and isinstance(default, float) else ""
        return f"{name}: {value!r} is {kind(value)} where {kind(default)} is expected{hint}"
    bounds = (descriptor.floating_point_range or descriptor.integer_range)[:1]
    limits = f" {bounds[0].from_value:g}..{bounds[0].to_value:g}" if bounds else ""
    return f"{name}: {value!r} is outside its range{limits}"


def declare_parameters(node: Node, parameters: dict) -> dict[str, str]:
    """Declare `parameters` (name -> (default, descriptor)) with their start-up values. One rclpy refuses is
    declared at its default instead and comes back as name -> one line, for configure to refuse."""
    problems = {}
    for name, (default, descriptor) in parameters.items():
        try:
            node.declare_parameter(name, default, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException):
            value = node._parameter_overrides[name].value  # rclpy's exception keeps no copy of the refused value
            node.declare_parameter(name, default, descriptor, ignore_override=True)
            problems[name] = value_problem(name, value, default, descriptor)
    return problems


@dataclass(frozen=True)
class ParameterRules:
    """What the descriptors cannot say: string choices, configure-time parameters, ordered pairs, and checks of
    values no descriptor range covers (an array's elements)."""

    choices: dict[str, tuple[str, ...]]  # string parameter -> the values it takes
    configure_time: frozenset[str]  # settable only while unconfigured (read at configure)
    ordered: tuple[tuple[str, str], ...] = ()  # (low, high): low must stay below high
    checks: dict[str, Callable[[object], str | None]] = field(default_factory=dict)  # name -> why a value fails

    def refusal(self, changes: dict, current: dict, state_label: str) -> str | None:
        """Why `changes` (name -> value) cannot apply on top of `current` in `state_label`; None when they can."""
        for name, value in changes.items():
            if name in self.configure_time and state_label != "unconfigured":
                return (f"{name} is read at configure and the node is {state_label}: deactivate and clean up the "
                        f"node, set {name}, then configure it again")
            if name in self.choices and value not in self.choices[name]:
                return f"{name} must be one of {self.choices[name]}, got '{value}'"
            problem = self.checks[name](value) if name in self.checks else None
            if problem:
                return f"{name}: {problem}"
        proposed = {**current, **changes}
        for low, high in self.ordered:
            if proposed[low] >= proposed[high]:
                return f"{low} ({proposed[low]}) must be below {high} ({proposed[high]})"
        return None

    def startup_refusal(self, values: dict, problems: dict[str, str]) -> str | None:
        """Configure's check of the start-up `values` (name -> value): the declaration `problems`, then the rules
        a runtime set gets; None when all pass. Several are joined into one line."""
        reasons = [*problems.values(), self.refusal(values, values, "unconfigured")]
        return "; ".join(reason for reason in reasons if reason) or None
