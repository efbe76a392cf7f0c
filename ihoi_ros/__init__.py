"""ROS 2 shell around ihoi_core: message conversion at the edge and the perception node."""
