"""Spinning an executor until ROS shuts down, without the shutdown race.

rclpy's ``Executor.spin`` checks ``context.ok()`` and then builds a wait set. When a signal
handler (rclpy installs one for SIGINT and SIGTERM) shuts the context down between the two, the
wait set's construction raises ``RCLError: the given context is not valid`` instead of the
``ExternalShutdownException`` a shutdown during the wait gives. Seen in CI: the node exited 1
on a clean SIGTERM. Both mean "ROS is shut down"; this module treats them alike, and any other
``RCLError`` (the context still valid) still propagates.
"""

from __future__ import annotations

from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

__all__ = ['spin_once_unless_shutdown', 'spin_until_shutdown']


def spin_once_unless_shutdown(executor: Executor, context: Context, timeout_sec: float) -> bool:
    """One ``spin_once``; False once ``context`` is shut down (before, during or by a race)."""
    if not context.ok():
        return False
    try:
        executor.spin_once(timeout_sec=timeout_sec)
    except ExternalShutdownException:
        return False
    except _rclpy.RCLError:
        if context.ok():
            raise
        return False
    return context.ok()


def spin_until_shutdown(executor: Executor, context: Context, timeout_sec: float = 0.1) -> None:
    """``executor.spin()`` that returns normally however the context is shut down."""
    while spin_once_unless_shutdown(executor, context, timeout_sec):
        pass
