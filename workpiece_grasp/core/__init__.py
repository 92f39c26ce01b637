"""Pure algorithms of the pipeline: numpy in, numpy out; no ROS, no simulator."""
