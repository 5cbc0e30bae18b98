"""In-test rclpy node on its own Context, spun in a thread; closed executor first, then the context, then the node."""
from __future__ import annotations

import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor

from robossm_ros.nodes.discovery import default_local_discovery


class TestNode:
    """A helper node joining ``domain_id``; use as a context manager."""

    __test__ = False  # not a pytest test class

    def __init__(self, domain_id: int, name: str = "test_harness"):
        self.ctx = rclpy.Context()
        default_local_discovery()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # ExternalShutdownException etc. at shutdown
            pass

    def call(self, srv_type, name: str, request=None, timeout_s: float = 30.0):
        """Call a service and wait for its response (the service must come up within the timeout)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise TimeoutError(f"service {name} not available after {timeout_s} s")
            fut = client.call_async(request or srv_type.Request())
            deadline = time.monotonic() + timeout_s
            while not fut.done():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"service {name} did not answer within {timeout_s} s")
                time.sleep(0.01)
            return fut.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.ctx)
        self._thread.join(timeout=5)
        self.node.destroy_node()

    def __enter__(self) -> "TestNode":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def wait_for(pred, timeout_s: float, what: str, interval_s: float = 0.02):
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(interval_s)
