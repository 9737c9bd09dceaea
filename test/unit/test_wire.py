"""The one JointState codec: exact CDR (as rosbags writes it), read by rclpy, strict on malformed bytes."""
import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from fts_control.ros.wire import JointStateWire, WireError, decode_data, encode

TS = get_typestore(Stores.ROS2_JAZZY)
LAYOUTS = [(("fts_z", "fts_z_true"), (2, 0, 2)), (("fts_z", "fts_z_true"), (2, 0, 0)), (("fts_piezo",), (1, 0, 1)),
           (("spindle",), (1, 1, 0)), (("a", "bb", "ccc"), (3, 3, 3)), ((), (0, 0, 0))]


def _rosbags_bytes(stamp_ns, names, p, v, e, frame_id=""):
    t = TS.types
    msg = t["sensor_msgs/msg/JointState"](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9,
                                                                                nanosec=stamp_ns % 10**9),
                                        frame_id=frame_id),
        name=list(names), position=np.array(p, dtype=float), velocity=np.array(v, dtype=float),
        effort=np.array(e, dtype=float))
    return bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/JointState"))


@pytest.mark.parametrize("names,lengths", LAYOUTS)
def test_bytes_equal_rosbags_and_rclpy_reads_them(names, lengths):
    n = sum(lengths)
    vals = [1e-6 * (i + 1) - 3e-7 for i in range(n)]
    p, v, e = vals[:lengths[0]], vals[lengths[0]:lengths[0] + lengths[1]], vals[lengths[0] + lengths[1]:]
    raw = JointStateWire(names, *lengths).pack(12_345_678_901_234, vals)
    assert raw == _rosbags_bytes(12_345_678_901_234, names, p, v, e) == encode(12_345_678_901_234, names, p, v, e)
    m = deserialize_message(raw, JointState)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12_345, 678_901_234)
    assert tuple(m.name) == names and list(m.position) == p and list(m.velocity) == v and list(m.effort) == e
    # and rosbags' strict reader takes them (no "extra bytes after the CDR payload")
    back = TS.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
    assert list(back.name) == list(names)


def test_rclpy_serialized_messages_are_read_padding_and_tail_ignored():
    w = JointStateWire(["fts_z", "fts_z_true"], position=2)
    m = JointState(name=["fts_z", "fts_z_true"], position=[1.5e-6, -2.0e-9])
    m.header.stamp.sec, m.header.stamp.nanosec = 7, 678_901_234
    raw = serialize_message(m)          # stale padding bytes and 8 bytes after the end (rmw_fastrtps)
    assert len(raw) > w.size
    assert w.unpack(raw) == (7 * 10**9 + 678_901_234, (1.5e-6, -2.0e-9))
    d = decode_data(raw)
    assert d.stamp_ns == 7 * 10**9 + 678_901_234 and d.name == ("fts_z", "fts_z_true")


def test_another_layout_is_not_read_as_this_one():
    a = JointStateWire(["fts_piezo"], position=1, effort=1)
    assert a.unpack(a.pack(5, (2e-5, 1.25))) == (5, (2e-5, 1.25))
    for other in (JointState(name=["fts_piezo"], position=[1.0], velocity=[2.0], effort=[3.0]),
                  JointState(name=["other"], position=[1.0], effort=[3.0]),
                  JointState(name=["fts_piezo"], position=[1.0])):
        assert a.unpack(serialize_message(other)) is None
    odd = JointState(name=["fts_piezo"], position=[1.0], effort=[3.0])
    odd.header.frame_id = "tool"
    assert a.unpack(serialize_message(odd)) is None


def test_malformed_bytes_raise_wire_error():
    good = encode(1, ["fts_piezo"], [1.0], [], [2.0])
    for bad in (b"", good[:10], b"\x01\x01\x00\x00" + good[4:], good + b"\x00" * 16,
                good[:16] + b"\xff\xff\xff\x7f" + good[20:]):
        with pytest.raises(WireError):
            decode_data(bad)
    nan = decode_data(encode(1, ["x"], [math.nan]))
    assert math.isnan(nan.position[0])           # NaN is a value: the input guard rejects it, not the codec
