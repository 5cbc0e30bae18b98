"""The executor every node spins on (robossm_ros.nodes.spin.node_executor)."""
from __future__ import annotations

import io
import sys

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from robossm_ros.nodes import spin

pytestmark = pytest.mark.ros


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=193)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.mark.skipif(spin.EventsExecutor is None, reason="this rclpy has no EventsExecutor")
def test_nodes_spin_on_the_events_executor_and_fall_back_without_a_stderr_fd(context, monkeypatch):
    """The events executor where it starts; it enables faulthandler, which needs sys.stderr's file descriptor
    (pytest's capture, a notebook): then the single-threaded one, not an error."""
    ex = spin.node_executor(context)
    assert not isinstance(ex, SingleThreadedExecutor) and type(ex).__name__ == "EventsExecutor"
    ex.shutdown()
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    ex = spin.node_executor(context)
    assert isinstance(ex, SingleThreadedExecutor)
    ex.shutdown()


def test_without_events_executor_nodes_spin_single_threaded(context, monkeypatch):
    monkeypatch.setattr(spin, "EventsExecutor", None)
    ex = spin.node_executor(context)
    assert isinstance(ex, SingleThreadedExecutor)
    ex.shutdown()
