"""The ROS-free core of sensplan: robot descriptions, payload, dynamics, the control law,
Bézier trajectories, the closed loop and its sensitivities, tubes, code generation.

Importing it does no work: environment defaults are set by the entry points
(`environment.configure`), caches and pools belong to the objects that use them.
"""
