"""ROS 2 glue: message conversions, the QoS profiles the nodes share, the spin loop, MCAP
recording, the robot and the plan for viewers, sens-replay."""
