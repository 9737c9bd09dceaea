"""The one JointState codec of the package: CDR bytes packed and unpacked without message objects.

Building a JointState in Python costs ~5 us and receiving one ~12-30 us (most of it is
creating the Python message object), against ~2 us for ``struct`` on the same bytes.  The
encoder and the command have a fixed layout (their names and array lengths never change),
so each side keeps one serialized template (:class:`JointStateWire`) and only re-packs the
stamp and the numbers.  On the wire they are ordinary ``sensor_msgs/JointState`` messages.

**The format** (OMG CDR, XCDR1 little endian, as rmw_fastrtps and rosbags write it):
a 4-byte encapsulation header ``00 01 00 00``; then, aligned relative to the byte after it,
``header.stamp.sec`` (int32), ``header.stamp.nanosec`` (uint32), ``header.frame_id``
(uint32 length including the NUL, the bytes, NUL), ``name`` (uint32 count, then each
string as above, each 4-aligned), and ``position``, ``velocity``, ``effort`` (each a uint32
count, 4-aligned, then float64 values, 8-aligned).  Padding is zero and nothing follows the
last field.  rclpy's ``serialize_message`` returns the same fields but leaves its buffer's
old bytes in the padding and 8 bytes after the end (seen with rmw_fastrtps on Jazzy), which
strict CDR readers such as ``rosbags`` refuse ("extra bytes after the CDR payload"); that
is why the templates are written here, not by rclpy.  ``test/unit/test_wire.py`` checks the
bytes against rosbags' serializer and that rclpy deserializes them to the same message.

Imports no rclpy (the offline recorder and the report use it too); :func:`decode`, the
general path to a ``sensor_msgs.msg.JointState`` object for a node, imports rclpy when called.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Sequence

ENCAPSULATION = b"\x00\x01\x00\x00"       # CDR, little endian
_BASE = len(ENCAPSULATION)                 # alignment is relative to the byte after the header
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
NS_PER_S = 1_000_000_000
#: longest name list or array a received message may declare (a 10 kHz sample has one or two)
MAX_ITEMS = 4096


class WireError(ValueError):
    """Bytes that are not a well-formed JointState of the expected layout."""


@dataclass(frozen=True)
class JointStateData:
    """A decoded JointState, in plain Python values (stamp in integer nanoseconds)."""

    stamp_ns: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


def _pad(buf: bytearray, n: int) -> None:
    buf.extend(b"\x00" * ((-(len(buf) - _BASE)) % n))


def _string(buf: bytearray, s: str) -> None:
    data = s.encode("utf-8") + b"\x00"
    _pad(buf, 4)
    buf += _U32.pack(len(data)) + data


def encode(stamp_ns: int, names: Sequence[str], position: Sequence[float] = (), velocity: Sequence[float] = (),
           effort: Sequence[float] = (), frame_id: str = "") -> bytes:
    """The exact CDR bytes of a ``sensor_msgs/JointState`` (see the module docstring)."""
    buf = bytearray(ENCAPSULATION)
    buf += _STAMP.pack(stamp_ns // NS_PER_S, stamp_ns % NS_PER_S)
    _string(buf, frame_id)
    _pad(buf, 4)
    buf += _U32.pack(len(names))
    for n in names:
        _string(buf, n)
    for values in (position, velocity, effort):
        _pad(buf, 4)
        buf += _U32.pack(len(values))
        if values:
            _pad(buf, 8)
            buf += struct.pack(f"<{len(values)}d", *values)
    return bytes(buf)


class _Reader:
    __slots__ = ("raw", "at", "fields")

    def __init__(self, raw: bytes) -> None:
        self.raw, self.at = raw, _BASE
        self.fields: list[tuple[int, int]] = []     # byte ranges of every length and string read

    def align(self, n: int) -> None:
        self.at = _BASE + (self.at - _BASE + n - 1) // n * n

    def take(self, n: int) -> bytes:
        if self.at + n > len(self.raw):
            raise WireError(f"truncated JointState: needs {self.at + n} bytes, has {len(self.raw)}")
        out = self.raw[self.at:self.at + n]
        self.at += n
        return out

    def u32(self) -> int:
        self.align(4)
        self.fields.append((self.at, self.at + 4))
        return _U32.unpack(self.take(4))[0]

    def count(self) -> int:
        n = self.u32()
        if n > MAX_ITEMS:
            raise WireError(f"JointState declares {n} items (more than {MAX_ITEMS})")
        return n

    def string(self) -> str:
        n = self.u32()
        if n == 0 or n > 1 << 16:
            raise WireError(f"bad string length {n}")
        data = self.take(n)
        self.fields.append((self.at - n, self.at))
        if data[-1:] != b"\x00":
            raise WireError("string without its NUL terminator")
        try:
            return data[:-1].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise WireError(f"string is not UTF-8: {exc}") from None

    def doubles(self) -> tuple[float, ...]:
        n = self.count()
        if not n:
            return ()
        self.align(8)
        return struct.unpack(f"<{n}d", self.take(8 * n))


def decode_data(raw: bytes | memoryview) -> JointStateData:
    """Any JointState from its CDR bytes, strictly: a malformed message raises :class:`WireError`.

    Up to 8 trailing bytes are allowed: rclpy's own ``serialize_message`` leaves 8.
    """
    raw = bytes(raw)
    if raw[:4] != ENCAPSULATION:
        raise WireError(f"not little-endian CDR (encapsulation {raw[:4].hex()})")
    r = _Reader(raw)
    sec, nsec = _STAMP.unpack(r.take(8))
    frame_id = r.string()
    names = tuple(r.string() for _ in range(r.count()))
    pos, vel, eff = r.doubles(), r.doubles(), r.doubles()
    if len(raw) - r.at > 8:
        raise WireError(f"{len(raw) - r.at} extra bytes after the JointState")
    return JointStateData(sec * NS_PER_S + nsec, frame_id, names, pos, vel, eff)


class JointStateWire:
    """One fixed JointState layout: ``names`` and the lengths of position, velocity, effort.

    ``pack(t_ns, values)`` gives the message's bytes; ``unpack(raw)`` gives (stamp ns,
    values) for bytes of this layout and None for any other layout (a peer's message, to be
    decoded the general way).  The layout check compares the encapsulation, every length and
    every string, so a message of another layout is never read as this one.
    """

    def __init__(self, names: Sequence[str], position: int = 0, velocity: int = 0, effort: int = 0) -> None:
        self.names = tuple(names)
        self.lengths = (position, velocity, effort)
        self.n = position + velocity + effort
        zeros = [0.0] * self.n
        raw = encode(0, self.names, zeros[:position], zeros[position:position + velocity],
                     zeros[position + velocity:])
        self.size = len(raw)
        self.stamp_at = _BASE
        # offsets of the float64 blocks, found by walking the layout (as the encoder wrote it)
        r = _Reader(raw)
        r.take(8)
        r.string()
        for _ in range(r.count()):
            r.string()
        self.blocks: list[tuple[int, struct.Struct, int]] = []      # (offset, struct, first value)
        first = 0
        for count in self.lengths:
            r.u32()
            if count:
                r.align(8)
                self.blocks.append((r.at, struct.Struct(f"<{count}d"), first))
                r.take(8 * count)
            first += count
        self.template = bytearray(raw)
        # the layout: the encapsulation, every length and every string; padding is not compared
        # (rclpy's serializer leaves stale bytes there)
        self._const = ((slice(0, 4), raw[:4]),) + tuple((slice(a, b), raw[a:b]) for a, b in r.fields)
        self._one = self.blocks[0] if len(self.blocks) == 1 else None

    def pack(self, t_ns: int, values: Sequence[float]) -> bytes:
        """Serialized message with this stamp (ns) and the numbers in position, velocity, effort order."""
        buf = self.template
        _STAMP.pack_into(buf, self.stamp_at, t_ns // NS_PER_S, t_ns % NS_PER_S)
        for at, fmt, first in self.blocks:
            fmt.pack_into(buf, at, *values[first:first + fmt.size // 8])
        return bytes(buf)

    def unpack(self, raw: bytes | memoryview) -> tuple[int, tuple[float, ...]] | None:
        """(stamp ns, numbers) from serialized bytes of this layout; None for another layout."""
        n = len(raw)
        if n < self.size or n > self.size + 8:
            return None
        for sl, value in self._const:
            if raw[sl] != value:
                return None
        sec, nsec = _STAMP.unpack_from(raw, self.stamp_at)
        one = self._one
        if one is not None:
            return sec * NS_PER_S + nsec, one[1].unpack_from(raw, one[0])
        out: list[float] = []
        for at, fmt, _ in self.blocks:
            out.extend(fmt.unpack_from(raw, at))
        return sec * NS_PER_S + nsec, tuple(out)


def decode(raw: bytes) -> Any:
    """The general, slow path for a node: any JointState as a ``sensor_msgs.msg.JointState``."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState
    return deserialize_message(raw, JointState)
