"""The stack in one command: the sens-bringup supervisor (the launch file and the one parameter
file sit beside this package)."""
