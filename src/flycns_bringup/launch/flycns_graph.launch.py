"""ros2 launch flycns_bringup flycns_graph.launch.py policy_dir:=/path/to/policies/flycns_b025

The FlyCNS graph on a regular ROS 2 Jazzy install: bus, sim, four limbs and a coordinator, or the
central node for a Central policy (the policy's manifest says which), and a recorder with
record:=FOLDER. The nodes and their parameters come from the definition scripts/start_graph uses
(flycns_bringup.launcher.node_specs, through flycns_bringup.launch_spec), and the arguments
(`--show-args`) take start_graph's defaults. Unlike start_graph, this neither waits for the run
nor prints its summary and has no timeout; for --rt-priority N, run `ros2 launch --launch-prefix
'chrt -f N' ...`; --netns and --no-auth have no counterpart. The sim and the bus write their
results into `out`, as into start_graph's run folder.
Packets are authenticated under the run's key: FLYCNS_BUS_KEY(_FILE) from the environment, else a
fresh key drawn here for this launch. It reaches the nodes through their environment, never a
parameter. A key drawn here is left as `out`/bus.key (owner-only, as the nodes' environments are)
for the audit of a bag recorded from this launch: `scripts/audit BAG --key-file OUT/bus.key`; a
key given in the environment is the user's and is not copied anywhere.
"""
import os
import pathlib

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from flycns_bridge import auth
from flycns_bringup.launch_spec import LAUNCH_ARGUMENTS, launch_config, launch_nodes
from flycns_bringup.launcher import leave_run_key


def _nodes(context, drawn_key: bytes | None) -> list[Node]:
    """The graph's nodes, once the launch arguments have values (the policy decides the nodes)."""
    values = {name: LaunchConfiguration(name).perform(context) for name in LAUNCH_ARGUMENTS}
    root = pathlib.Path(os.environ.get("FLYCNS_ROOT", pathlib.Path.cwd()))
    cfg = launch_config(values, root)
    nodes = [Node(package=package, executable=executable, name=name, parameters=[params], additional_env=env)
             for package, executable, name, params, env in launch_nodes(cfg)]
    if drawn_key is not None:
        leave_run_key(drawn_key, [cfg.out])  # launch_nodes made the folder
    return nodes


def generate_launch_description() -> LaunchDescription:
    drawn = None if auth.key_from_env() else auth.new_key()
    hand_over = [] if drawn is None else [SetEnvironmentVariable(auth.KEY_ENV, drawn.hex())]
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=doc)
         for name, (default, doc) in LAUNCH_ARGUMENTS.items()] + hand_over
        + [OpaqueFunction(function=_nodes, kwargs={"drawn_key": drawn})])
