"""Tool paths handed over on a topic are parsed off the control thread; the node switches once parsing is done.

A table of 10^6 rows took 2.33 s to parse in the controller's control thread (the loop stood
still).  :class:`PathWorker` parses the YAML message and builds the path
(:func:`fts_control.core.reference.from_spec`) on a thread of its own, cooperatively
(:func:`fts_control.core.toolpath_table.cooperative`: it pauses every few hundred rows so
the control thread gets the interpreter at once), and hands the result to the node in the
node's own thread through a guard condition the executor serves: the node then requests
the switch, which takes effect at the next spindle index.  The newest message wins: one
handed over while another is parsed replaces it when the first is done.
"""
from __future__ import annotations

import threading
from typing import Any, Callable, Mapping

from ..core import reference
from ..core.toolpath_table import cooperative


class PathWorker:
    """``submit(text, base)``; ``done(result, error)`` is called later in the executor's thread.

    ``result`` is ``(path, given)`` of ``reference.from_spec`` or None; ``error`` the refusal's
    message (a ValueError's text: a name and a line, never a file's content) or "".
    """

    def __init__(self, node: Any, done: Callable[[Any, str], None]) -> None:
        self._done = done
        self._cv = threading.Condition()
        self._job: tuple[str, dict] | None = None
        self._results: list[tuple[Any, str]] = []
        self.busy = False
        self.parsed = 0
        self._closed = False
        self._gc = node.create_guard_condition(self._deliver)
        self._thread = threading.Thread(target=self._run, name="fts-tool-path-parser", daemon=True)
        self._thread.start()

    def submit(self, text: str, base: Mapping[str, Any]) -> None:
        """Parse ``text`` against the parameters ``base`` (copied now) on the worker."""
        with self._cv:
            self._job = (text, dict(base))
            self._cv.notify()

    @property
    def pending(self) -> bool:
        with self._cv:
            return self.busy or self._job is not None or bool(self._results)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._job is not None or self._closed)
                if self._closed:
                    return
                (text, base), self._job = self._job, None
                self.busy = True
            try:
                with cooperative():
                    result, error = reference.from_spec(text, base), ""
            except RecursionError:
                result, error = None, "tool path: nested too deep"
            except Exception as exc:  # any refusal is the sender's, reported; the worker goes on
                result, error = None, str(exc)[:500] or type(exc).__name__
            with self._cv:
                self._results.append((result, error))
                self.busy = False
                self.parsed += 1
            self._gc.trigger()

    def deliver(self) -> None:
        """Hand the finished results to ``done`` now, in the caller's thread (a wait that cannot spin)."""
        self._deliver()

    def _deliver(self) -> None:
        with self._cv:
            results, self._results = self._results, []
        for result, error in results:
            self._done(result, error)
