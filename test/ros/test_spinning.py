"""The spin loop ends normally however ROS is shut down, including the race rclpy's own
``spin()`` loses (context shut down between its ``ok()`` check and building the wait set)."""

from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip('rclpy')
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy  # noqa: E402

from deblursr_ros.spinning import spin_for_unless_shutdown, spin_until_shutdown  # noqa: E402


class StaleOk:
    """A context whose first ``ok()`` answers True after it was shut down: the race, made
    deterministic."""

    def __init__(self, context) -> None:
        self.context = context
        self.calls = 0

    def ok(self) -> bool:
        self.calls += 1
        return True if self.calls == 1 else self.context.ok()


def make_executor(context):
    node = rclpy.create_node('spin_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    return node, executor


def test_rclpy_spin_once_on_a_shut_down_context_raises_rclerror(ros_context) -> None:
    # The failure mode itself, so this file notices if rclpy ever changes it.
    _node, executor = make_executor(ros_context)
    executor.spin_once(timeout_sec=0.01)
    ros_context.shutdown()
    with pytest.raises(_rclpy.RCLError, match='context is not valid'):
        executor.spin_once(timeout_sec=0.01)


def test_the_race_ends_the_loop_instead_of_raising(ros_context) -> None:
    # The executor's own loop checks its context, then builds the wait set: a shutdown between
    # the two is the RCLError above, raised from inside spin_until_future_complete.
    _node, executor = make_executor(ros_context)
    executor.spin_once(timeout_sec=0.01)
    ros_context.shutdown()

    class Racing:
        def spin_until_future_complete(self, future, timeout_sec: float) -> None:
            executor.spin_once(timeout_sec=timeout_sec)  # the real RCLError of a dead context

    stale = StaleOk(ros_context)
    assert spin_for_unless_shutdown(Racing(), stale, 0.01) is False
    assert stale.calls == 2  # it did spin, hit the RCLError and then asked again


def test_an_rclerror_with_the_context_still_valid_propagates(ros_context) -> None:
    class Broken:
        def spin_until_future_complete(self, future, timeout_sec: float) -> None:
            raise _rclpy.RCLError('something else failed')

    with pytest.raises(_rclpy.RCLError, match='something else'):
        spin_for_unless_shutdown(Broken(), ros_context, 0.01)


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_spin_until_shutdown_returns_when_another_thread_shuts_down(ros_context, kind) -> None:
    from deblursr_ros.node import make_executor as node_executor

    node = rclpy.create_node('spin_test', context=ros_context)
    executor = node_executor(kind, ros_context)
    executor.add_node(node)
    timer = threading.Timer(0.3, ros_context.shutdown)
    timer.start()
    done = threading.Event()

    def spin() -> None:
        spin_until_shutdown(executor, ros_context, timeout_sec=0.05)
        done.set()

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    assert done.wait(5.0), 'spin_until_shutdown did not return after the shutdown'
    timer.join()
    executor.remove_node(node)
    executor.shutdown()
    node.destroy_node()


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_one_turn_runs_every_callback_that_comes_in_it(ros_context, kind) -> None:
    # what the loop is for: many callbacks a turn, not one (the EventsExecutor's spin_once)
    from deblursr_ros.node import make_executor as node_executor

    node = rclpy.create_node('spin_test', context=ros_context)
    fired: list[int] = []
    node.create_timer(0.01, lambda: fired.append(1))
    executor = node_executor(kind, ros_context)
    executor.add_node(node)
    try:
        assert spin_for_unless_shutdown(executor, ros_context, 0.3) is True
        assert len(fired) >= 10, f'{len(fired)} timer callbacks in a 0.3 s turn'
    finally:
        executor.remove_node(node)
        executor.shutdown()
        node.destroy_node()
