"""1 kHz task-space torque controller node for a simulated or real Panda."""
