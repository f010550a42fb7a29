"""The parameters a ROS command line gives every node, read before rclpy starts (as rcl merges them)."""
from flycns_bridge.ros_args import cli_parameters


def test_param_rules_are_read_as_yaml_values():
    argv = ["limb_node", "--ros-args", "-p", "limb:=2", "--param", "qos:='throttled_40000'", "-p", "noise:=false"]
    assert cli_parameters(argv) == {"limb": 2, "qos": "throttled_40000", "noise": False}


def test_only_the_ros_args_sections_count():
    argv = ["prog", "-p", "limb:=1", "--ros-args", "-p", "limb:=2", "--", "-p", "limb:=3"]
    assert cli_parameters(argv) == {"limb": 2}


def test_rules_for_one_node_are_left_to_rcl():
    assert cli_parameters(["x", "--ros-args", "-p", "limb_2:qos:=best_effort", "-r", "__node:=limb_2"]) == {}


def test_a_params_files_wildcard_section_counts_in_command_line_order(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    qos: throttled_20000\n    limb: 3\n"
                      "limb_1:\n  ros__parameters:\n    qos: best_effort\n")
    assert cli_parameters(["x", "--ros-args", "-p", "qos:=reliable", "--params-file", str(params)]) == {
        "qos": "throttled_20000", "limb": 3}
    assert cli_parameters(["x", "--ros-args", "--params-file", str(params), "-p", "qos:=reliable"]) == {
        "qos": "reliable", "limb": 3}


def test_an_unreadable_params_file_is_left_to_rcl(tmp_path):
    assert cli_parameters(["x", "--ros-args", "--params-file", str(tmp_path / "missing.yaml")]) == {}
