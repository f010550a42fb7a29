"""Recorder node: the bus topics (or all FlyCNS topics) into a rosbag2-compatible MCAP bag.

Raw subscriptions hand over the CDR bytes as they crossed DDS, and those bytes go into the bag
unchanged. The recorder joins the bus handshake (it acks EPISODE_START once all its readers are
matched), so a run does not start before it can hear everything. SIGINT or the bus's STOP slot
closes the bag cleanly; if the process is killed instead, every flushed chunk stays readable.
The slots it acts on pass the same checks as every node's (auth.open_signed: one BusSlot, and
its MAC under the run's key from FLYCNS_BUS_KEY(_FILE)), so a forged STOP is
recorded, as everything on the topic is, but does not close the bag. Without the key it warns
at start, and any STOP closes it.
"""
from __future__ import annotations

import time
from typing import Callable

from flycns_msgs.msg import BusSlot, SlotAck
from rclpy.node import Node

from . import topics
from .bag import BagWriter, qos_yaml
from .node_common import BusReporter, Wiring, param, spin, when_ready

FLUSH_PERIOD_S = 1.0


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        folder = param(self, "bag", "", "bag folder to create (must not exist or be empty)")
        if not folder:
            raise ValueError("parameter 'bag' (the output folder) is required")
        everything = bool(param(self, "all", False, "record every FlyCNS topic, not only the bus"))
        self.handshake = bool(param(self, "handshake", True, "join the bus start handshake"))
        architecture = param(self, "architecture", "modular", "modular | central: which writers to wait for")
        wiring = self.wiring = Wiring(self, "recorder", architecture, recorder="all" if everything else "bus")
        self.bag = BagWriter(folder)
        self.bus = BusReporter(wiring, SlotAck.ROLE_RECORDER, joins_late=not self.handshake)
        # The slots it acts on are the ones it records, from one subscription: an EPISODE_START it
        # acks is in the bag, and that slot is what tells the audit the bag heard the episode begin.
        act = wiring.opener(topics.SLOT_TOPIC, self.on_slot, self.bus.reject)
        for topic in topics.recorded(wiring.recorder):
            spec = wiring.profile(topic.name)
            depth = wiring.qos(topic.name).depth
            self.bag.add_topic(topic.name, topic.type, qos_yaml(spec.reliable, depth))
            then = act if topic.name == topics.SLOT_TOPIC else None
            wiring.subscribe(topic.name, lambda raw, t=topic.name, then=then: self._record(t, raw, then), raw=True)
        self.create_timer(FLUSH_PERIOD_S, self.bag.flush)
        self.finished = False
        self.get_logger().info(f"recording {len(topics.recorded(wiring.recorder))} topics into {self.bag.folder}")

    def _record(self, topic: str, raw: bytes, then: Callable[[bytes], None] | None) -> None:
        self.bag.write(topic, raw, time.time_ns())
        if then is not None:
            then(raw)

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.follows(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START and self.handshake and self.bus.new_episode(slot):
            self._ack_when_hearing(slot)
        elif slot.phase == BusSlot.PHASE_STOP:
            # The stats of the last step and the STOP slot itself are in; let stragglers land.
            self.create_timer(0.2, self._done)

    def _ack_when_hearing(self, slot: BusSlot) -> None:
        # Every writer of every recorded topic is matched (and so is each reader of its acks).
        when_ready(self, self.wiring.ready, lambda: self.bus.ack_start(int(slot.episode)))

    def _done(self) -> None:
        self.finished = True

    def close(self) -> None:
        self.bag.close()
        self.get_logger().info(f"bag closed: {self.bag.message_count} messages in {self.bag.folder}")


def main(args: list[str] | None = None) -> int:
    return spin(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
