"""Sensitivity-aware trajectory planning for a Panda with an uncertain payload."""
