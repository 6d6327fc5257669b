"""Simulation: the built-in MAVLink vehicle and the deterministic scheduler and mission flights."""
