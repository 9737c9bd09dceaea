"""A node's logger without rclpy's per-call source lookup (issue 12).

rclpy's :class:`~rclpy.impl.rcutils_logger.RcutilsLogger` names the caller of every log call with
``inspect.getframeinfo``, which reads the caller's source file (``findsource``: ``stat`` and ``lstat`` of each
path element, the lines from ``linecache``).  In the composed real-time cell that ran on the slow thread, beside
the hot one on its CPU: profiled 2026-12-24 (composed, rate 1.0, 10 iterations), 18 log calls took 205 ms of the
slow thread's 506 ms of jobs, ~11 ms each, and whatever the slow thread holds at the hot thread's wake-up is
a late sample (README, Real time).  The same lookup is a known cost of rclpy's logger (rai-opensource/synchros2
#84 caches it; ros2/rclpy#775 for disabled severities).

:class:`NodeLogger` gives the same record: the same C call (``rclpy_logging_rcutils_log``: the console, the log
file and ``/rosout``), the logger's name, the severity, the message, and the caller's function, file and line, taken
from the caller's frame (``sys._getframe``) without reading the source.  A call with a filter (``once``,
``throttle_duration_sec``, ``skip_first``) is rclpy's own, unchanged: the filters keep their per-caller state
there.  Everything else (``get_child``, ``set_level``, ``name``, ...) is the wrapped logger's.

:class:`FastLog` puts it behind a node's :meth:`get_logger` (a mixin listed before ``Node``/``LifecycleNode``).
Where the rclpy at hand lacks the private C entry points, the wrapped logger is used as it is (said once,
through it).
"""
from __future__ import annotations

import os
import sys
from typing import Any

from rclpy.logging import LoggingSeverity

try:
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    _ENABLED_FOR = _rclpy.rclpy_logging_logger_is_enabled_for
    _LOG = _rclpy.rclpy_logging_rcutils_log
except (ImportError, AttributeError):        # pragma: no cover - another rclpy: its own logger
    _ENABLED_FOR = _LOG = None

DEBUG, INFO, WARN, ERROR, FATAL = (LoggingSeverity.DEBUG, LoggingSeverity.INFO, LoggingSeverity.WARN,
                                   LoggingSeverity.ERROR, LoggingSeverity.FATAL)


class NodeLogger:
    """``RcutilsLogger``'s record at a frame lookup's cost (see the module)."""

    __slots__ = ("_inner", "name")

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.name = inner.name

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._inner, attr)

    def _emit(self, message: Any, severity: LoggingSeverity, kwargs: dict, frame: Any) -> bool:
        if kwargs or _LOG is None:
            # a filter keeps per-caller state in rclpy's logger (and names the caller there): rclpy's own call
            return self._inner.log(message, severity, **kwargs)
        if not _ENABLED_FOR(self.name, severity):
            return False
        code = frame.f_code
        _LOG(severity, self.name, str(message), code.co_name, os.path.abspath(code.co_filename), frame.f_lineno)
        return True

    def log(self, message: Any, severity: Any, **kwargs: Any) -> bool:
        """Log ``message`` at ``severity`` (rclpy's ``log``); False if the severity is disabled or a filter
        held it back."""
        return self._emit(message, LoggingSeverity(severity), kwargs, sys._getframe(1))

    def debug(self, message: Any, **kwargs: Any) -> bool:
        return self._emit(message, DEBUG, kwargs, sys._getframe(1))

    def info(self, message: Any, **kwargs: Any) -> bool:
        return self._emit(message, INFO, kwargs, sys._getframe(1))

    def warning(self, message: Any, **kwargs: Any) -> bool:
        return self._emit(message, WARN, kwargs, sys._getframe(1))

    warn = warning

    def error(self, message: Any, **kwargs: Any) -> bool:
        return self._emit(message, ERROR, kwargs, sys._getframe(1))

    def fatal(self, message: Any, **kwargs: Any) -> bool:
        return self._emit(message, FATAL, kwargs, sys._getframe(1))


class FastLog:
    """Mixin: the node's :meth:`get_logger` is a :class:`NodeLogger` around rclpy's (made at the first call)."""

    def get_logger(self) -> Any:
        lg = self.__dict__.get("_node_logger")
        if lg is None:
            lg = NodeLogger(super().get_logger())
            self.__dict__["_node_logger"] = lg
        return lg
