"""The MAVLink shell: the autopilot link, the executor around it, signing, clocks, real-time settings."""
