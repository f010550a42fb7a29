"""Bringing up the FlyCNS graph: the launcher behind scripts/start_graph, a ros2 launch file, and run plots."""
