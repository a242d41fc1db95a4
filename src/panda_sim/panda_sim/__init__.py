"""MuJoCo simulation of the Panda with an uncertain payload (ROS-free core)."""
