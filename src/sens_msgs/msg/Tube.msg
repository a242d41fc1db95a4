# Nominal evolution of some signals and the radius of their uncertainty tube.

# Component names (e.g. "x", "y", "z" or joint names).
string[] names
# Sample times, s from start of the trajectory.
float64[] times
# Nominal values, row-major: time, component (units of each component).
float64[] nominal
# Tube radius (half-width) around nominal, same layout and units.
float64[] radius
