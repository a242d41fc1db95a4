"""MuJoCo simulation of the arm with an uncertain payload: the model, its stepping (ROS-free)
and the sim node."""
