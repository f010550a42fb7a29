"""Named QoS profiles and the Fast DDS flow-controller XML of throttled ones."""
import xml.etree.ElementTree as ET

import pytest

from flycns_bridge import qos, topics

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_named_profiles_parse():
    assert qos.parse_profile("reliable").reliable
    assert not qos.parse_profile("best_effort").reliable
    spec = qos.parse_profile("throttled_20000")
    assert spec.bytes_per_second == 20000 and spec.bytes_per_period == 2000


@pytest.mark.parametrize("name", ["fast", "throttled_", "throttled_abc", "throttled_9000"])
def test_bad_profile_names_are_refused_with_the_accepted_forms(name):
    with pytest.raises(ValueError, match="throttled"):
        qos.parse_profile(name)


def test_overrides_parse_and_check_each_profile():
    assert qos.parse_overrides("/limb_2/ascending=best_effort, /limb_0/descending=throttled_16000") == {
        "/limb_2/ascending": "best_effort", "/limb_0/descending": "throttled_16000"}
    with pytest.raises(ValueError):
        qos.parse_overrides("limb_2/ascending=reliable")
    with pytest.raises(ValueError):
        qos.parse_overrides("/limb_2/ascending=nope")


def test_throttled_topics_get_a_flow_controller_named_by_the_ros_topic(tmp_path):
    env = qos.throttle_env({"/limb_2/ascending": "throttled_16000", "/limb_1/ascending": "reliable"},
                           tmp_path / "p.xml")
    assert env["RMW_FASTRTPS_PUBLICATION_MODE"] == "ASYNCHRONOUS"
    root = ET.parse(env["FASTRTPS_DEFAULT_PROFILES_FILE"]).getroot()
    controllers = root.findall(".//f:flow_controller_descriptor", NS)
    assert len(controllers) == 1
    assert controllers[0].find("f:max_bytes_per_period", NS).text == "1600"
    assert controllers[0].find("f:period_ms", NS).text == str(qos.THROTTLE_PERIOD_MS)
    writers = root.findall("f:data_writer", NS)
    assert [w.get("profile_name") for w in writers] == ["/limb_2/ascending"]
    name = controllers[0].find("f:name", NS).text
    assert writers[0].find(".//f:flow_controller_name", NS).text == name


def test_unthrottled_processes_keep_synchronous_publishing(tmp_path):
    assert qos.throttle_env({"/limb_2/ascending": "reliable"}, tmp_path / "p.xml") == {}
    assert not (tmp_path / "p.xml").exists()


@pytest.mark.parametrize("text", ["/limb_2/ascendng=best_effort", "/limb_9/ascending=reliable"])
def test_an_override_naming_no_topic_of_the_table_is_refused(text):
    with pytest.raises(ValueError, match="no such topic"):
        qos.parse_overrides(text)


@pytest.mark.parametrize("topic", ["/bus/slot", "/bus/ack_ascend", "/bus/stats", "/odom", "/cmd_vel"])
def test_an_override_on_a_topic_that_keeps_its_own_qos_is_refused(topic):
    with pytest.raises(ValueError, match="keeps its own QoS"):
        qos.parse_overrides(f"{topic}=best_effort")


def test_overrides_on_data_topics_are_taken():
    assert qos.parse_overrides("/limb_1/command=best_effort") == {"/limb_1/command": "best_effort"}


def test_a_throttled_default_covers_only_the_packet_topics_the_node_writes():
    assert qos.written_profiles("limb_2", "throttled_40000", {}) == {"/limb_2/ascending": "throttled_40000"}
    assert set(qos.written_profiles("coordinator", "throttled_40000", {})) == {
        f"/limb_{i}/descending" for i in range(4)}
    assert qos.written_profiles("sim", "throttled_40000", {}) == {}
    assert qos.written_profiles("limb_2", "reliable", {"/limb_2/command": "throttled_20000",
                                                       "/limb_1/ascending": "throttled_20000"}) == {
        "/limb_2/command": "throttled_20000"}


def test_a_throttled_qos_limits_the_packet_topics_and_leaves_the_data_topics_reliable():
    assert qos.topic_profile("/limb_0/ascending", "throttled_40000", {}) == "throttled_40000"
    assert qos.topic_profile("/limb_0/state", "throttled_40000", {}) == "reliable"
    assert qos.topic_profile("/limb_0/state", "throttled_40000", {"/limb_0/state": "throttled_20000"}) == \
        "throttled_20000"
    assert qos.topic_profile("/limb_0/state", "best_effort", {}) == "best_effort"
    assert qos.topic_profile("/bus/slot", "best_effort", {}) == "reliable"


@pytest.mark.parametrize("default, overrides", [("throttled_40000", {}), ("best_effort", {}),
                                                ("reliable", {"/limb_2/command": "throttled_20000"}),
                                                ("throttled_40000", {"/body/state": "throttled_20000"})])
def test_every_topic_a_node_wires_throttled_is_in_its_profile_file(default, overrides):
    for node in topics.table_nodes("modular", "all") | topics.table_nodes("central"):
        wired = {t: qos.topic_profile(t, default, overrides) for t in topics.written_by(node)
                 if topics.BY_NAME[t].kind in qos.OVERRIDABLE}
        throttled = {t: p for t, p in wired.items() if qos.parse_profile(p).bytes_per_second}
        in_file = qos.written_profiles(node, default, overrides)
        assert {t: p for t, p in in_file.items() if qos.parse_profile(p).bytes_per_second} == throttled, node


def test_a_throttle_is_in_force_only_where_the_environment_names_its_flow_controller(tmp_path):
    wanted = {"/limb_2/ascending": "throttled_16000"}
    assert qos.throttle_problem({"/limb_2/ascending": "reliable"}, {}) is None
    assert qos.throttle_problem(wanted, qos.throttle_env(wanted, tmp_path / "mine.xml")) is None
    problem = qos.throttle_problem(wanted, {})
    assert "/limb_2/ascending=throttled_16000" in problem and "(unset)" in problem
    other_rate = qos.throttle_env({"/limb_2/ascending": "throttled_20000"}, tmp_path / "other.xml")
    assert qos.throttle_problem(wanted, other_rate) is not None
    synchronous = {**qos.throttle_env(wanted, tmp_path / "sync.xml"), qos.MODE_ENV: "SYNCHRONOUS"}
    assert qos.throttle_problem(wanted, synchronous) is not None
    (tmp_path / "broken.xml").write_text("<profiles")
    assert qos.throttle_problem(wanted, {qos.PROFILES_ENV: str(tmp_path / "broken.xml"),
                                         qos.MODE_ENV: "ASYNCHRONOUS"}) is not None
