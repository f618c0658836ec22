"""Applications on top of the core and the ROS layer: the demo, benchmarks, reliability runs."""
