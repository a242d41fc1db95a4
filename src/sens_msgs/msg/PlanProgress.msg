# Progress of a running trajectory optimisation.

# Optimiser iteration number (0 = initial guess).
uint32 iteration
# Current cost value (dimensionless objective).
float64 cost
# Largest constraint violation (<= 0 means feasible).
float64 worst_constraint
# Wall-clock time since the solve started, s.
float64 elapsed
# Name of the current stage (e.g. "init", "opt", "done").
string stage
