"""ros2cli's spellings of a double (``1200``, ``1.0e9``) are taken as doubles (issue 14 item 8).

In-process: a controller node is built on its own context (no peer, no DDS traffic needed),
and its parameters are set as ``ros2 param set`` would send them (an INTEGER, a STRING) and
as ``-p name:=1200`` would give them at start-up.
"""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from fts_control.core import params as P  # noqa: E402
from fts_control.ros import parameters  # noqa: E402

pytestmark = pytest.mark.node


@pytest.fixture()
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=231)
    yield ctx
    ctx.try_shutdown()


def _controller(context, overrides=()):
    from fts_control.ros.controller_node import ControllerNode
    return ControllerNode(context=context, parameter_overrides=list(overrides))


def test_coerce_is_exact_and_leaves_the_rest_to_the_range_check():
    kn = P.SPEC_BY_NAME["smc.k_n"]
    assert parameters.coerce(kn, 1200) == 1200.0 and isinstance(parameters.coerce(kn, 1200), float)
    assert parameters.coerce(kn, "1.0e9") == 1.0e9
    assert parameters.coerce(kn, " 15 ") == 15.0
    for kept in ("fast", "nan", "inf", True, [1.0]):
        assert parameters.coerce(kn, kept) is kept
    ints = next(s for s in P.SPECS if s.kind is int)
    assert parameters.coerce(ints, 5.0) == 5 and isinstance(parameters.coerce(ints, 5.0), int)
    assert parameters.coerce(ints, 5.5) == 5.5            # not whole: refused later by the range check


def test_param_set_integer_and_string_for_a_double(context):
    node = _controller(context)
    try:
        res = node.set_parameters([Parameter("smc.k_n", value=1200)])[0]
        assert res.successful, res.reason
        got = node.get_parameter("smc.k_n")
        assert got.type_ == Parameter.Type.DOUBLE and got.value == 1200.0
        res = node.set_parameters([Parameter("smc.k_n", value="1.4e3")])[0]
        assert res.successful, res.reason
        assert node.get_parameter("smc.k_n").value == 1400.0
        # a string that is not a number stays refused, with the parameter's range in the reason
        res = node.set_parameters([Parameter("smc.k_n", value="fast")])[0]
        assert not res.successful
        assert node.get_parameter("smc.k_n").value == 1400.0
        # out of range after coercion: still refused (ROS's descriptor range names it)
        hi = P.SPEC_BY_NAME["smc.k_n"].hi
        res = node.set_parameters([Parameter("smc.k_n", value=int(hi) * 10)])[0]
        assert not res.successful and "out of range" in res.reason
        assert node.get_parameter("smc.k_n").value == 1400.0
    finally:
        node.destroy_node()


def test_start_up_override_integer_for_a_double(context):
    node = _controller(context, [Parameter("smc.k_n", value=1300)])
    try:
        assert not node.start_errors, node.start_errors
        got = node.get_parameter("smc.k_n")
        assert got.type_ == Parameter.Type.DOUBLE and got.value == 1300.0
    finally:
        node.destroy_node()
