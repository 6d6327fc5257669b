"""Scheduling: flight-time compute admission, the latency model, inference, the mission executor."""
