"""Who sent a message: ``take`` with the publisher's GID, for a raw subscription taken inline.

rclpy (7.1, Jazzy) returns a message info without the publisher GID: ``take_message`` gives
``source_timestamp``, ``received_timestamp`` and the sequence numbers only, although rmw fills
``rmw_message_info_t.publisher_gid`` on every take.  So :class:`InfoTaker` calls
``rcl_take_serialized_message`` itself, through ctypes, on the subscription's rcl handle: the
same call rclpy's raw take makes, into one reused buffer, with the full message info.

**Relied on** (besides rclpy's, named in :mod:`fts_control.ros.inline_loop`): ``librcl.so`` and
``librcutils.so`` loaded by rclpy (found by name), ``rcl_take_serialized_message``,
``rcutils_get_default_allocator``, ``rcutils_uint8_array_init`` / ``_fini``, the layout of
``rmw_message_info_t`` and ``rcutils_uint8_array_t`` in Jazzy (``RMW_GID_STORAGE_SIZE`` 16), and
``Subscription.handle.pointer`` (the ``rcl_subscription_t *``).  If any of it is missing the
taker says so (``available`` False, ``reason``) and falls back to rclpy's take, without a GID.

The GID is an int: its 16 bytes little-endian, equal to :func:`gid_key` of the
``endpoint_gid`` that ``Node.get_publishers_info_by_topic`` reports for the same publisher
(checked by ``test/node``).
"""
from __future__ import annotations

import ctypes
from typing import Any, Sequence

RCL_RET_OK = 0


class _Allocator(ctypes.Structure):
    _fields_ = [("allocate", ctypes.c_void_p), ("deallocate", ctypes.c_void_p), ("reallocate", ctypes.c_void_p),
                ("zero_allocate", ctypes.c_void_p), ("state", ctypes.c_void_p)]


class _Uint8Array(ctypes.Structure):
    _fields_ = [("buffer", ctypes.c_void_p), ("buffer_length", ctypes.c_size_t),
                ("buffer_capacity", ctypes.c_size_t), ("allocator", _Allocator)]


class _Gid(ctypes.Structure):
    # const char *implementation_identifier; uint8_t data[16], read as two little-endian words
    _fields_ = [("implementation", ctypes.c_void_p), ("lo", ctypes.c_uint64), ("hi", ctypes.c_uint64)]


class _MessageInfo(ctypes.Structure):
    _fields_ = [("source_timestamp", ctypes.c_int64), ("received_timestamp", ctypes.c_int64),
                ("publication_sequence_number", ctypes.c_uint64), ("reception_sequence_number", ctypes.c_uint64),
                ("publisher_gid", _Gid), ("from_intra_process", ctypes.c_bool)]


def gid_key(gid: Sequence[int] | bytes) -> int:
    """A GID's 16 bytes (``endpoint_gid`` of the graph, or bytes) as the int :attr:`InfoTaker.gid` gives."""
    return int.from_bytes(bytes(gid)[:16], "little")


#: what the graph (rmw_dds_common's graph cache) names the node of an endpoint whose node info has not come yet
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"


def node_fqn(info: Any) -> str | None:
    """The fully qualified node name of a graph endpoint (``TopicEndpointInfo``); None while the graph does not
    know it yet: DDS discovers an endpoint before its participant's node info arrives (then ROS says
    ``_NODE_NAME_UNKNOWN_``), and such an endpoint is neither the node looked for nor another one."""
    if info.node_name.startswith(UNKNOWN_NODE) or info.node_namespace.startswith("_NODE_NAMESPACE_UNKNOWN"):
        return None
    return f"{info.node_namespace.rstrip('/')}/{info.node_name}"


_libs: tuple[Any, Any] | None = None


def _load() -> tuple[Any, Any]:
    global _libs
    if _libs is None:
        rcl = ctypes.CDLL("librcl.so")
        rcutils = ctypes.CDLL("librcutils.so")
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = [ctypes.POINTER(_Uint8Array), ctypes.c_size_t,
                                                     ctypes.POINTER(_Allocator)]
        rcutils.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_Uint8Array)]
        rcl.rcl_take_serialized_message.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Uint8Array),
                                                    ctypes.POINTER(_MessageInfo), ctypes.c_void_p]
        rcl.rcl_take_serialized_message.restype = ctypes.c_int32
        _libs = (rcl, rcutils)
    return _libs


class InfoTaker:
    """``take()`` the next raw message of a subscription (bytes, or None); ``gid``: its publisher's.

    One per subscription (:func:`taker`), used from one thread (the inline loop's); ``gid`` and
    ``source_timestamp`` describe the message the last ``take()`` returned.  The subscription must
    be raw (``create_subscription(..., raw=True)``) and outlive the taker.
    """

    def __init__(self, sub: Any, capacity: int = 1024) -> None:
        self.sub = sub
        self.available = False
        self.reason = ""
        self._info = _MessageInfo()
        self._gid = self._info.publisher_gid
        if not getattr(sub, "raw", False):
            self.reason = "the subscription is not raw"
            return
        try:
            rcl, rcutils = _load()
            self._array = _Uint8Array()
            alloc = rcutils.rcutils_get_default_allocator()
            if rcutils.rcutils_uint8_array_init(ctypes.byref(self._array), capacity, ctypes.byref(alloc)) != 0:
                raise OSError("rcutils_uint8_array_init failed")
            self._fini = rcutils.rcutils_uint8_array_fini
            self._take = rcl.rcl_take_serialized_message
            self._ptr = ctypes.c_void_p(sub.handle.pointer)
        except (OSError, AttributeError, TypeError) as exc:
            self.reason = f"rcl message info not reachable ({type(exc).__name__}: {exc})"
            return
        self._args = (self._ptr, ctypes.byref(self._array), ctypes.byref(self._info), None)
        self.available = True

    def take(self) -> bytes | None:
        """The next message's serialized bytes, or None when there is none."""
        if not self.available:
            got = self.sub.handle.take_message(self.sub.msg_type, self.sub.raw)
            return None if got is None else got[0]
        if self._take(*self._args) != RCL_RET_OK:
            return None                  # RCL_RET_SUBSCRIPTION_TAKE_FAILED: nothing there (or an error)
        arr = self._array
        return ctypes.string_at(arr.buffer, arr.buffer_length)

    @property
    def gid(self) -> int | None:
        """The publisher GID of the last message taken (None without message info)."""
        if not self.available:
            return None
        g = self._gid
        return g.hi << 64 | g.lo

    @property
    def source_timestamp(self) -> int:
        """When the publisher sent the last message taken, ns (its clock)."""
        return self._info.source_timestamp

    def __del__(self) -> None:
        if getattr(self, "available", False):
            self.available = False
            try:
                self._fini(ctypes.byref(self._array))
            except (TypeError, AttributeError, OSError):   # interpreter shutdown: ctypes may be gone already
                pass


def taker(sub: Any) -> InfoTaker:
    """The one :class:`InfoTaker` of ``sub`` (the inline loop and a node's own catch-up take share it)."""
    t = getattr(sub, "_fts_info_taker", None)
    if t is None:
        t = InfoTaker(sub)
        sub._fts_info_taker = t
    return t
