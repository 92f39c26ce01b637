"""The ROS 2 nodes: thin glue between messages, numpy and `workpiece_grasp.core`."""
