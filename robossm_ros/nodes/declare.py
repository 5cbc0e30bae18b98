"""The ROS side of :class:`~robossm_ros.nodes.params.ParamSpec`: how every node declares its table and
refuses a request before rclpy does.

Each parameter is declared with a descriptor that carries its description, when it may change
(``additional_constraints``), ``read_only`` for one fixed at start-up, and the integer or floating-point
range of a number, so ``ros2 param describe`` shows what it means and what it accepts. rclpy enforces
those ranges with reasons that name no unit or meaning; the node's own check (its ``validate``) names both,
so :func:`declare_parameters` and :func:`request_refusal` run it first.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

from robossm_ros.nodes.params import WHEN, ParamSpec, request_problem, undeclared_overrides

Validate = Callable[[str, Any], "str | None"]


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The descriptor ``spec`` is declared with (what ``ros2 param describe`` shows)."""
    desc = ParameterDescriptor(description=spec.description, dynamic_typing=spec.dynamic_typing,
                               read_only=spec.read_only, additional_constraints=WHEN[spec.when][0])
    if spec.bounds is not None and spec.type_name == "INTEGER":
        desc.integer_range = [IntegerRange(from_value=int(spec.bounds[0]), to_value=int(spec.bounds[1]), step=1)]
    elif spec.bounds is not None:
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.bounds[0]),
                                                        to_value=float(spec.bounds[1]), step=0.0)]
    return desc


def declare_parameters(node, specs: Iterable[ParamSpec], validate: Validate, prefix: str = "") -> None:
    """Declare every parameter of ``specs`` on ``node``, then warn about overrides that name none of them.

    Raises:
        ValueError: ``prefix`` + the node's reason for a start-up override outside its parameter's range
            (rclpy could not declare it; its own refusal names no unit or meaning).
    """
    overrides = getattr(node, "_parameter_overrides", {})  # rclpy has no public accessor
    for spec in specs:
        override = overrides.get(spec.name)
        if override is not None and spec.outside_range(override.value):
            lo, hi = spec.bounds
            raise ValueError(prefix + (validate(spec.name, override.value)
                                       or f"{spec.name} must be in [{lo:g}, {hi:g}], got {override.value!r}"))
        # any type for a dynamically typed one (prompt_bags: `prompt_bags:=[]` arrives untyped)
        node.declare_parameter(spec.name, spec.default, descriptor(spec))
    warn_undeclared_overrides(node)


def first_problem(node, specs: Iterable[ParamSpec], validate: Validate) -> str | None:
    """The node's reason against the first of its current values it does not accept, or None."""
    for spec in specs:
        bad = validate(spec.name, node.get_parameter(spec.name).value)
        if bad:
            return bad
    return None


def warn_undeclared_overrides(node) -> None:
    """Log a warning naming every start-up override (``-p NAME:=VALUE``, a params file) that is none of
    ``node``'s parameters: rclpy keeps such overrides (in ``Node._parameter_overrides``, which has no
    public accessor) without a word, so a typo would leave a parameter at its default silently."""
    warning = undeclared_overrides(getattr(node, "_parameter_overrides", {}), node.list_parameters([], 0).names,
                                   node.get_name())
    if warning:
        node.get_logger().warning(warning)


def request_refusal(node, parameter_list, validate: Validate,
                    busy: Callable[[str], str | None] = lambda name: None) -> str | None:
    """Why a set-parameters request to ``node`` must be refused before rclpy sees it, or None.

    Args:
        parameter_list: the requested rclpy Parameters.
        validate: the node's value check (name, value) -> reason or None.
        busy: name -> why the parameter cannot change now (None: it can), besides being read-only.

    Returns:
        a reason naming every offending parameter and what it expects (unknown, read-only, of the wrong
        type or an unacceptable value).
    """
    declared = {}
    for name in node.list_parameters([], 0).names:
        d = node.describe_parameter(name)
        declared[name] = (None if d.dynamic_typing else Parameter.Type(d.type).name, bool(d.read_only) or busy(name))
    return request_problem([(p.name, p.type_.name, p.value) for p in parameter_list], declared, node.get_name(),
                           validate)
