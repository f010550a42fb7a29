"""A node of the throttle test: limb 2's packet writer, started as a graph node is (node_common.spin,
parameters from its command line), that sends a burst of BURST packets once a reader matches."""
import sys

from rclpy.node import Node

from flycns_bridge.node_common import Wiring, spin
from flycns_bridge.topics import limb_topic

BURST = 60
TOPIC = limb_topic(2, "ascending")


class BurstWriter(Node):
    def __init__(self) -> None:
        super().__init__("limb_2")
        self.pub = Wiring(self, "limb_2", "modular", recorder="none").publisher(TOPIC)
        self.timer = self.create_timer(0.05, self.burst)

    def burst(self) -> None:
        if self.pub.get_subscription_count() < 1:
            return
        self.timer.cancel()
        for step in range(BURST):
            self.pub.publish(self.pub.new(step=step))


if __name__ == "__main__":
    sys.exit(spin(BurstWriter, None, "limb_2"))
