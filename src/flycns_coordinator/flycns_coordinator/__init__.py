"""Coordinator node: runs the exported coordinator module and its descending send gates."""
