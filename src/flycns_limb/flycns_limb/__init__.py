"""Limb node: runs the exported limb module and its ascending send gate."""
