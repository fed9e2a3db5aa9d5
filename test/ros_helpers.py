"""Helpers for the tests that use ROS: contexts, bounded spinning, message collectors."""

import signal
import time
from typing import Callable, List

import rclpy
from rclpy.node import Node

from wmr_control.ros.runtime import init_context, make_executor


class RosHarness:
    """A fresh context, an executor, and the nodes of one test; ``close`` cleans up."""

    def __init__(self, domain_id: int, args=None):
        self.context = init_context(args, domain_id=domain_id)
        self.executor = make_executor(self.context)
        self.nodes: List[Node] = []

    def add(self, node: Node) -> Node:
        """Spin ``node`` with the others."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str) -> Node:
        """Create a plain node for the test's own publishers and subscriptions."""
        return self.add(Node(name, context=self.context))

    def spin_until(self, condition: Callable[[], bool], timeout_s: float = 10.0) -> bool:
        """Spin until ``condition()`` holds or ``timeout_s`` passes; True if it held."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return condition()

    def spin_for(self, seconds: float) -> None:
        """Spin for a fixed wall time (used only to show that something does NOT happen)."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        """Stop the nodes that have a stop hook (as run_node does), destroy them, shut down."""
        for node in self.nodes:
            stop = getattr(node, 'stop', None)
            if callable(stop):
                stop()
        self.executor.shutdown(timeout_sec=1.0)
        for node in self.nodes:
            node.destroy_node()
        if self.context.ok():
            rclpy.shutdown(context=self.context)


class Collector:
    """Subscribes to a topic and keeps every message."""

    def __init__(self, node: Node, msg_type, topic: str, qos=100):
        self.messages = []
        self.subscription = node.create_subscription(msg_type, topic, self.messages.append, qos)

    def hears(self, publisher) -> bool:
        """Whether both ends have matched: only then is the publisher's next message kept."""
        return publisher.get_subscription_count() > 0 and \
            self.subscription.get_publisher_count() > 0

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def last(self):
        """The newest message."""
        return self.messages[-1]


def interrupt(processes) -> List[tuple]:
    """SIGINT each process still running (as ros2 launch ends); give (out, err, code) each."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    return [process.communicate(timeout=20) + (process.returncode,) for process in processes]
