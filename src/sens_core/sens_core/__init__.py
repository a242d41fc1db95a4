"""The ROS-free core of sensplan: robot descriptions, payload, dynamics, the control law,
Bézier trajectories, the closed loop and its sensitivities, tubes, code generation."""
