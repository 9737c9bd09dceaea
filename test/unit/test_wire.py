"""The fixed-layout JointState codec: the bytes are rclpy's own; other layouts fall back."""
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from fts_control.ros.wire import JointStateWire


def test_round_trip_through_rclpy_both_ways():
    w = JointStateWire(["fts_z", "fts_z_true"], position=2)
    raw = w.pack(12_345_678_901_234, (1.5e-6, -2.0e-9))
    m = deserialize_message(raw, JointState)
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (12_345, 678_901_234)
    assert list(m.name) == ["fts_z", "fts_z_true"] and list(m.position) == [1.5e-6, -2.0e-9]
    m.header.stamp.sec = 7
    assert w.unpack(serialize_message(m)) == (7 * 10**9 + 678_901_234, (1.5e-6, -2.0e-9))


def test_padding_does_not_matter_but_layout_does():
    a = JointStateWire(["fts_piezo"], position=1, effort=1)
    b = JointStateWire(["fts_piezo"], position=1, effort=1)       # its own template, own padding bytes
    assert a.unpack(b.pack(5, (2e-5, 1.25))) == (5, (2e-5, 1.25))
    for other in (JointState(name=["fts_piezo"], position=[1.0], velocity=[2.0], effort=[3.0]),
                  JointState(name=["other"], position=[1.0], effort=[3.0]),
                  JointState(name=["fts_piezo"], position=[1.0])):
        assert a.unpack(serialize_message(other)) is None
    odd = JointState(name=["fts_piezo"], position=[1.0], effort=[3.0])
    odd.header.frame_id = "tool"
    assert a.unpack(serialize_message(odd)) is None
