"""State estimation from autopilot telemetry, and identifying the tracking model of Phi from a flight."""
