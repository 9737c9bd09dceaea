"""Per-sample JointState messages as CDR bytes: packed and unpacked without building messages.

Building a JointState in Python costs ~5 us and receiving one ~12-30 us (most of it
is creating the Python message object), against ~2 us for ``struct`` on the same
bytes.  The encoder and the command have a fixed layout (their names and array
lengths never change), so each side keeps one serialized template (made by rclpy's
own serializer, so the bytes are exactly what rclpy would send) and only re-packs the
stamp and the numbers.  On the wire they are ordinary ``sensor_msgs/JointState``
messages: ``ros2 topic echo`` and ``ros2 bag record`` see no difference.

A received message whose layout differs (other names, other lengths: a peer that is
not one of these nodes) is decoded the slow, general way.
"""
from __future__ import annotations

import struct
from typing import Sequence

from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

_STAMP = struct.Struct("<iI")
_SEC, _NSEC = 0x1A2B3C4D, 0x0F1E2D3C          # sentinels located in the serialized template


def _sentinel(i: int) -> float:
    return 1.2345678901234567e-7 * (i + 3) + 7.0


class JointStateWire:
    """One fixed JointState layout: ``names`` and the lengths of position, velocity, effort."""

    def __init__(self, names: Sequence[str], position: int = 0, velocity: int = 0, effort: int = 0) -> None:
        self.names = list(names)
        lengths = (position, velocity, effort)
        values = [_sentinel(i) for i in range(sum(lengths))]
        p, v = values[:position], values[position:position + velocity]
        e = values[position + velocity:]
        msg = JointState(name=self.names, position=p, velocity=v, effort=e)
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SEC, _NSEC
        raw = serialize_message(msg)
        self.template = bytearray(raw)
        self.stamp_at = raw.index(_STAMP.pack(_SEC, _NSEC))
        self.n = len(values)
        self.blocks: list[tuple[int, struct.Struct, int, int]] = []   # (offset, struct, first, count)
        first = 0
        for count in lengths:
            if count:
                at = raw.index(struct.pack("<d", values[first]))
                fmt = struct.Struct(f"<{count}d")
                if fmt.unpack_from(raw, at) != tuple(values[first:first + count]):
                    raise ValueError("unexpected JointState serialization")
                self.blocks.append((at, fmt, first, count))
            first += count
        # the layout is frame_id, the names and the array lengths; padding bytes carry whatever the
        # serializer left there, so only these fields are compared, at their offsets
        self._fields = self._layout_fields(raw, lengths)
        self._end = max(at + fmt.size for at, fmt, _, _ in self.blocks) if self.blocks else len(raw)
        self._one = self.blocks[0][1] if len(self.blocks) == 1 else None
        self._check = tuple((slice(a, b), value) for (a, b), value in self._fields)

    def _layout_fields(self, raw: bytes, lengths: Sequence[int]) -> list[tuple[tuple[int, int], bytes]]:
        """(byte range, content) of every length and string between the stamp and the numbers (CDR walk)."""
        u32 = struct.Struct("<I")
        base = 4                                   # after the encapsulation header
        at = self.stamp_at + 8
        out = []

        def align(pos: int, n: int) -> int:
            return base + (pos - base + n - 1) // n * n

        def string(pos: int) -> int:
            pos = align(pos, 4)
            n = u32.unpack_from(raw, pos)[0]
            out.append(((pos, pos + 4 + n), bytes(raw[pos:pos + 4 + n])))
            return pos + 4 + n
        at = string(at)                            # frame_id
        at = align(at, 4)
        count = u32.unpack_from(raw, at)[0]
        out.append(((at, at + 4), bytes(raw[at:at + 4])))
        at += 4
        for _ in range(count):
            at = string(at)
        for n in lengths:
            at = align(at, 4)
            out.append(((at, at + 4), bytes(raw[at:at + 4])))
            at += 4
            if n:
                at = align(at, 8) + 8 * n
        return out

    def pack(self, t_ns: int, values: Sequence[float]) -> bytes:
        """Serialized message with this stamp (ns) and the numbers in position, velocity, effort order."""
        buf = self.template
        _STAMP.pack_into(buf, self.stamp_at, t_ns // 1_000_000_000, t_ns % 1_000_000_000)
        for at, fmt, first, count in self.blocks:
            fmt.pack_into(buf, at, *values[first:first + count])
        return bytes(buf)

    def unpack(self, raw: bytes) -> tuple[int, tuple[float, ...]] | None:
        """(stamp ns, numbers) from serialized bytes of this layout; None for another layout."""
        if len(raw) < self._end:
            return None
        for sl, value in self._check:
            if raw[sl] != value:
                return None
        sec, nsec = _STAMP.unpack_from(raw, self.stamp_at)
        if self._one is not None:
            return sec * 1_000_000_000 + nsec, self._one.unpack_from(raw, self.blocks[0][0])
        out: list[float] = []
        for at, fmt, _, _ in self.blocks:
            out.extend(fmt.unpack_from(raw, at))
        return sec * 1_000_000_000 + nsec, tuple(out)


def decode(raw: bytes) -> JointState:
    """The general, slow path: any JointState."""
    return deserialize_message(raw, JointState)
