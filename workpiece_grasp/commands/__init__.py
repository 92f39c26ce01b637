"""Implementations of the `workpiece-grasp` sub-commands that run without the simulator."""
