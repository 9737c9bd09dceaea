"""The main of a node process (``ros2 run``): init, build, the inline loop, a clean end."""
from __future__ import annotations

import sys
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from ..core import params as P
from .inline_loop import InlineLoop


def run_node(label: str, make: Callable[[], Any], argv: list[str] | None = None,
             prepare: Callable[[Any, SingleThreadedExecutor], int | None] | None = None,
             done: Callable[[Any], bool] = lambda node: False,
             finish: Callable[[Any, SingleThreadedExecutor], None] | None = None) -> int:
    """Run one node process to its end; returns the exit code.

    ``make()`` builds the node; a start-up fault (a bad parameter file, an out-of-range
    value, rcl refusing the arguments) prints one line naming it and gives exit code 2.
    The node's ``hot()`` subscriptions are taken inline, its ``tick`` (if any) paces the
    loop.  ``prepare`` may return an exit code to stop before the loop; ``finish`` runs
    after it unless rclpy was shut down (SIGINT).  A SIGINT at any moment ends the process
    with exit code 0.
    """
    args = list(argv if argv is not None else sys.argv)
    try:
        _check_params_files(args)
        rclpy.init(args=args)
    except P.ParameterError as exc:
        return _startup_fault(label, exc)
    except _rclpy.RCLError as exc:      # rcl refused the arguments (a malformed --ros-args)
        return _startup_fault(label, exc)
    made: list = []
    try:
        made.append(make())
        return _spin(made[0], prepare, done, finish, made)
    except (P.ParameterError, ValueError) as exc:
        return _startup_fault(label, exc)
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        shutdown_quietly(*made)


def _check_params_files(args: list[str]) -> None:
    """A malformed ``--params-file``: our message naming the file, not rcl's traceback."""
    for i, a in enumerate(args[:-1]):
        if a == "--params-file":
            P.read_yaml(args[i + 1])


def _startup_fault(label: str, exc: Exception) -> int:
    print(f"{label}: {exc}", file=sys.stderr)
    return 2


def _spin(node: Any, prepare, done, finish, made: list) -> int:
    ex = SingleThreadedExecutor()
    made.append(ex)
    ex.add_node(node)
    loop = InlineLoop(ex, log=node.get_logger().error)
    node.callback_errors = loop.errors          # shown on the node's /diagnostics
    for sub, handler in node.hot():
        loop.add(sub, handler)
    loop.tick = getattr(node, "tick", None)
    loop.min_period = getattr(node, "min_period", 0.0)
    if prepare is not None:
        rc = prepare(node, ex)
        if rc is not None:
            return rc
    loop.run_until(lambda: done(node))
    if rclpy.ok() and finish is not None:
        finish(node, ex)
    return 0


def shutdown_quietly(*owned: Any) -> None:
    """Destroy ``owned`` (nodes, executors), shut rclpy down, then destroy the default context.

    rclpy.try_shutdown races with rclpy's own SIGINT handler: 'already called' is fine.  The
    explicit destroys are there because rclpy's shutdown leaves the DDS participant alive until
    its objects are collected, and what is still alive when the process exits is deleted by
    Fast DDS's factory destructor: a controller once spun there at 100 % CPU and never exited
    after SIGINT (install test, fresh-clone CI; gdb: ``DomainParticipantImpl::disable``).
    """
    # executors first: they hold the nodes
    for thing in sorted(owned, key=lambda t: not isinstance(t, SingleThreadedExecutor)):
        try:
            if isinstance(thing, SingleThreadedExecutor):
                thing.shutdown(timeout_sec=0.0)
            else:
                thing.destroy_node()
        except Exception:         # (already destroyed, or shut down by the signal handler: nothing left to free)
            pass
    try:
        if rclpy.ok():
            rclpy.try_shutdown()
    except _rclpy.RCLError:       # rcl_shutdown already called on the given context
        pass
    try:
        rclpy.get_default_context().destroy()
    except Exception:             # (an entity still holds it: it is freed with the process)
        pass
