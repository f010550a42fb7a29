"""Watching the ROS graph from a test: wait, spinning a throwaway node, until a condition on the
graph holds while the processes under test keep running."""
import subprocess
import time
from typing import Callable

import rclpy
from rclpy.node import Node


def wait_on_graph(holds: Callable[[Node], bool], procs: list[subprocess.Popen], seconds: float = 90.0) -> bool:
    """Whether `holds(node)` came true within `seconds`; a process under test that exits first fails
    the test."""
    rclpy.init()
    node = rclpy.create_node("flycns_test_graph_watch")
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            if holds(node):
                return True
            assert all(p.poll() is None for p in procs), "a node under test exited"
            rclpy.spin_once(node, timeout_sec=0.2)
        return False
    finally:
        node.destroy_node()
        rclpy.shutdown()
