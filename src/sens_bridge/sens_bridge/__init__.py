"""The bridge between the ROS 2 stack and a real Franka arm, and sens-fr3-sim."""
