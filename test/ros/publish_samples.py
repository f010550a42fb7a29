"""Second process of the two-process test: publishes each sample until it is killed."""
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy

from msg_samples import TOPICS, samples


def main() -> None:
    rclpy.init()
    node = rclpy.create_node("flycns_test_publisher")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {topic: node.create_publisher(cls, topic, qos) for topic, cls in TOPICS.items()}
    msgs = samples()
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        for topic, pub in pubs.items():
            pub.publish(msgs[topic])
        time.sleep(0.05)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
