"""The topic table: who writes and reads each topic, and what the nodes derive from it."""
import pytest

from flycns_bridge import topics
from flycns_bridge.bus_spec import NUM_LIMBS
from flycns_bridge.topics import readers, writers


@pytest.mark.parametrize("recorder, extra", [("none", 0), ("bus", 1)])
def test_a_limb_s_packets_reach_the_coordinator_and_the_bus_and_a_bus_recorder(recorder, extra):
    assert readers("/limb_2/ascending", "modular", recorder) == 2 + extra
    assert readers("/limb_2/descending", "modular", recorder) == 2 + extra
    assert readers(topics.ASCEND_ACK_TOPIC, "modular", recorder) == 2 + extra
    assert readers(topics.DESCEND_ACK_TOPIC, "modular", recorder) == 1 + NUM_LIMBS + extra


def test_data_topics_are_recorded_only_by_an_all_topics_recorder():
    assert readers("/limb_0/command", "modular", "bus") == 1
    assert readers("/limb_0/command", "modular", "all") == 2
    assert readers(topics.BODY_TOPIC, "central", "all") == 2  # the central node and the recorder


def test_every_graph_node_answers_the_bus_and_hears_its_slots():
    assert writers(topics.ACK_TOPIC, "modular") == 6 and writers(topics.ACK_TOPIC, "central") == 2
    assert writers(topics.ACK_TOPIC, "modular", "bus") == 7  # the recorder joins the handshake
    assert readers(topics.SLOT_TOPIC, "modular", "bus") == 7
    assert readers(topics.ACT_SLOT_TOPIC, "modular") == NUM_LIMBS
    assert readers(topics.ACT_SLOT_TOPIC, "central") == 0


def test_the_central_baseline_has_no_bus_traffic():
    for topic in topics.PACKET_TOPICS:
        assert writers(topic, "central") == 0
    assert writers("/limb_1/command", "central") == 1 and readers("/limb_1/state", "central") == 1


def test_what_each_node_writes():
    assert topics.written_by("limb_0") == {"/limb_0/ascending", "/limb_0/command", topics.ACK_TOPIC,
                                           topics.ASCEND_ACK_TOPIC}
    assert topics.written_by("coordinator") - topics.CONTROL_TOPICS == {
        topics.limb_topic(i, "descending") for i in range(NUM_LIMBS)}
    assert {"/joint_states", "/odom", "/clock", topics.BODY_TOPIC} <= topics.written_by("sim")


def test_a_bus_recorder_records_what_an_audit_needs_and_nothing_else():
    bus = {t.name for t in topics.recorded("bus")}
    assert bus == set(topics.PACKET_TOPICS) | set(topics.SLOT_TOPICS) | set(topics.ACK_TOPICS) | {topics.STATS_TOPIC}
    assert {t.name for t in topics.recorded("all")} == {t.name for t in topics.TOPICS}
    assert topics.recorded("none") == ()


def test_unknown_architectures_and_recorder_scopes_are_refused():
    with pytest.raises(ValueError, match="architecture"):
        readers(topics.SLOT_TOPIC, "ring")
    with pytest.raises(ValueError, match="recorder scope"):
        topics.recorded("everything")


def test_every_packet_topic_names_its_channel():
    for topic, (direction, limb) in topics.PACKET_CHANNELS.items():
        assert topics.packet_topic(direction, limb) == topic
    assert len(topics.PACKET_CHANNELS) == 2 * NUM_LIMBS


def test_a_node_gone_from_a_running_graph_drops_out_of_the_counts():
    # A dead bus recorder: the limbs' packets and every ack are then read by one node fewer.
    assert readers("/limb_2/ascending", "modular", "bus", absent=frozenset({"recorder"})) == 2
    assert readers(topics.ACK_TOPIC, "modular", "bus", absent=frozenset({"recorder"})) == 1
    assert writers(topics.ACK_TOPIC, "modular", "bus", absent=frozenset({"recorder"})) == 6
    # A dead limb in realtime: the sim's state for it has no reader left but an all-topics recorder.
    assert readers("/limb_1/state", "modular", "all", absent=frozenset({"limb_1"})) == 1
    assert writers("/limb_1/ascending", "modular", absent=frozenset({"limb_1"})) == 0
    assert readers("/limb_2/state", "modular", "all", absent=frozenset({"limb_1"})) == 2  # the others stay


def test_the_table_names_every_node_of_a_graph():
    assert topics.table_nodes("modular", "bus") == {"bus", "sim", *topics.LIMBS, "coordinator", "recorder"}
    assert topics.table_nodes("central") == {"bus", "sim", "central"}
