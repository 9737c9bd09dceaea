"""The ROS parameter bridge: every parameter declared from the one table (:mod:`fts_control.core.params`).

Each parameter is declared with its description, range and read-only flag (``ros2 param
describe`` shows them); ``ros2 param set`` is validated against the same table and refused
with the reason, so a node never runs with a value the offline experiment would reject.

Live parameters (``Spec.live``: gains, ``persistence.save_period``, ``spindle.rpm``) are taken while
running.  Every other parameter is fixed while the node runs: a plain node declares it read-only;
a lifecycle node that re-reads its parameters at configure (the controller: ``reconfigurable``)
accepts it only while unconfigured, so the safety limits change only through a reconfigure
(deactivate, cleanup, set, configure, activate), and a refusal names that way.
"""
from __future__ import annotations

import math
from typing import Any, Callable, Iterable

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ..core import params as P


def coerce(spec: P.Spec, value: Any) -> Any:
    """``value`` in the ROS type of ``spec`` where that is exact, else ``value`` unchanged.

    ``ros2 param set`` (and ``-p name:=value``) type a value by its YAML spelling: ``1200`` arrives as
    an INTEGER and ``1.0e9`` (no sign in the exponent, YAML 1.1) as a STRING, both refused by ROS for a
    DOUBLE parameter with a bare "wrong parameter type".  An integer, or a string that reads as a
    finite number, is taken as the double it names; a whole double for an integer parameter as that
    integer.  Everything else keeps its type, and the table's check then refuses it with the range.
    """
    if isinstance(value, bool):
        return value
    kind = spec.kind
    if kind is float:
        if isinstance(value, int):
            return float(value)
        if isinstance(value, str):
            try:
                number = float(value.strip())
            except ValueError:
                return value
            return number if math.isfinite(number) else value
    elif kind is int and isinstance(value, float) and math.isfinite(value) and value == int(value):
        return int(value)
    elif kind is list and isinstance(value, (list, tuple)) and value and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        return [float(v) for v in value]
    return value


def _coerced(prm: Parameter) -> Parameter:
    spec = P.SPEC_BY_NAME.get(prm.name)
    if spec is None or prm.type_ == Parameter.Type.NOT_SET:
        return prm
    value = coerce(spec, prm.value)
    if value is prm.value:
        return prm
    return Parameter(prm.name, value=value)


def accept_numeric_spellings(node: Node) -> None:
    """Take ``1200`` and ``1.0e9`` for a double (see :func:`coerce`): at start-up and in ``ros2 param set``.

    The start-up overrides are coerced in place before they are declared (rclpy keeps them in
    ``Node._parameter_overrides``); a set request through a pre-set callback, which runs before
    ROS checks the type.
    """
    overrides = getattr(node, "_parameter_overrides", None)
    if isinstance(overrides, dict):
        for name, prm in list(overrides.items()):
            overrides[name] = _coerced(prm)
    node.add_pre_set_parameters_callback(lambda parameters: [_coerced(p) for p in parameters])


def _descriptor(spec: P.Spec, reconfigurable: bool = False) -> ParameterDescriptor:
    when = "live" if spec.live else ("set while unconfigured, taken at configure" if reconfigurable
                                     else "fixed at start-up")
    d = ParameterDescriptor(description=f"{spec.description}; allowed {spec.range_text()}; {when}",
                            read_only=not (spec.live or reconfigurable))
    if spec.kind is float and spec.lo is not None and spec.hi is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi), step=0.0)]
    elif spec.kind is int and spec.lo is not None and spec.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    return d


def declare_parameters(node: Node, roles: Iterable[str], errors: list[str] | None = None,
                       reconfigurable: bool = False) -> dict[str, Any]:
    """Declare every parameter of these roles from the one table (fts_control.core.params).

    ``reconfigurable``: a lifecycle node that reads its parameters again at configure; its
    non-live parameters are not read-only to ROS (see :func:`live_parameter_guard`).

    Returns the validated values.  An override (``--params-file``, ``-p``) that is out of
    range or mistyped raises ParameterError naming the parameter and its allowed range;
    with an ``errors`` list, the faults are collected there instead (the parameter keeps its
    default), so that a managed node can refuse to configure and still exist.
    """
    roles = set(roles) | {"all"}
    values: dict[str, Any] = {}
    faults: list[str] = []
    accept_numeric_spellings(node)
    for spec in P.SPECS:
        if spec.node not in roles:
            continue
        try:
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec, reconfigurable))
        except Exception as exc:  # InvalidParameterValueException / InvalidParameterTypeException
            faults.append(f"parameter '{spec.name}': {exc}; allowed {spec.range_text()} ({spec.description})")
            param = node.declare_parameter(spec.name, spec.default, _descriptor(spec, reconfigurable),
                                           ignore_override=True)
        value = param.value
        values[spec.name] = list(value) if spec.kind is list else value
    node._fts_declared = set(values)   # the rules between parameters apply among these
    if faults:
        if errors is None:
            raise P.ParameterError("; ".join(faults))
        errors.extend(faults)
    try:
        return P.validate(values, source=f"node {node.get_fully_qualified_name()}", declared=set(values))
    except P.ParameterError as exc:
        if errors is None:
            raise
        errors.append(str(exc))
        return values


def current_values(node: Node, roles: Iterable[str]) -> dict[str, Any]:
    """The node's declared parameter values now (after any ros2 param set), validated."""
    roles = set(roles) | {"all"}
    values = {}
    for spec in P.SPECS:
        if spec.node in roles:
            v = node.get_parameter(spec.name).value
            values[spec.name] = list(v) if spec.kind is list else v
    return P.validate(values, source=f"node {node.get_fully_qualified_name()}", declared=set(values))


def live_parameter_guard(node: Node, current: dict[str, Any],
                         apply: Callable[[dict[str, Any]], None],
                         unconfigured: Callable[[], bool] | None = None) -> None:
    """Validate every ``ros2 param set`` against the table; refuse with the reason, else apply.

    ``unconfigured`` (a lifecycle node declared ``reconfigurable``): while it returns True, the
    non-live parameters are accepted too (validated; taken at the next configure).
    """

    def on_set(parameters) -> SetParametersResult:
        proposed = dict(current)
        for prm in parameters:
            spec = P.SPEC_BY_NAME.get(prm.name)
            if spec is None:
                continue    # a ROS-side parameter (use_sim_time ...)
            if not spec.live and unconfigured is not None and not unconfigured():
                return SetParametersResult(successful=False, reason=(
                    f"'{prm.name}' is not live: it changes only through a lifecycle reconfigure "
                    "(deactivate, cleanup, set it, configure, activate)"))
            if not spec.live and unconfigured is None:
                return SetParametersResult(successful=False, reason=f"'{prm.name}' is fixed at start-up "
                                           "(restart the node to change it)")
            value = list(prm.value) if spec.kind is list else prm.value
            try:
                proposed[prm.name] = spec.check(value)
            except P.ParameterError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        try:
            P.check_consistency(proposed, getattr(node, "_fts_declared", None))
            apply(proposed)
        except (P.ParameterError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        current.clear()
        current.update(proposed)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
