"""Spinning an executor until ROS shuts down, without the shutdown race, and without a trip
through Python between callbacks.

rclpy's ``Executor.spin`` checks ``context.ok()`` and then builds a wait set. When a signal
handler (rclpy installs one for SIGINT and SIGTERM) shuts the context down between the two, the
wait set's construction raises ``RCLError: the given context is not valid`` instead of the
``ExternalShutdownException`` a shutdown during the wait gives. Seen in CI: the node exited 1
on a clean SIGTERM. Both mean "ROS is shut down"; this module treats them alike, and any other
``RCLError`` (the context still valid) still propagates.

Each turn of the loop spins for up to ``timeout_sec`` (``spin_until_future_complete`` on a
future that never completes): the EventsExecutor runs every callback in that time from its C++
loop. ``spin_once`` per callback cost the main thread 61 us of CPU a message against 43 (1,000
raw messages/s from another process, empty callback; ``bench/bench_node_gil.py``), time it holds
the GIL that the inference workers wait for. The EventsExecutor's own ``spin()`` does not return
when a signal shuts the context down (Jazzy), so the loop keeps a timeout and checks the context
between turns.
"""

from __future__ import annotations

from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.task import Future

__all__ = ['spin_for_unless_shutdown', 'spin_until_shutdown']


def spin_for_unless_shutdown(executor: Executor, context: Context, timeout_sec: float) -> bool:
    """Run the callbacks that come within ``timeout_sec``; False once ``context`` is shut down
    (before, during or by a race)."""
    if not context.ok():
        return False
    try:
        # a fresh future each turn: each call adds a done-callback to the one it is given
        executor.spin_until_future_complete(Future(), timeout_sec=timeout_sec)
    except ExternalShutdownException:
        return False
    except _rclpy.RCLError:
        if context.ok():
            raise
        return False
    return context.ok()


def spin_until_shutdown(executor: Executor, context: Context, timeout_sec: float = 0.1) -> None:
    """``executor.spin()`` that returns normally however the context is shut down."""
    while spin_for_unless_shutdown(executor, context, timeout_sec):
        pass
