"""Simulation: the built-in MAVLink vehicle, the deterministic scheduler and mission flights, and the soak."""
