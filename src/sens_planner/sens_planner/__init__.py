"""Sensitivity-aware trajectory planning: the optimizer (INIT, OPT), its node and sens-plan."""
