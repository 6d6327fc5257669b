"""The executor's exit codes: what a script or a service manager learns from how a flight ended."""

EXIT_OK = 0                 # mission complete
EXIT_INCOMPLETE = 1         # stopped (time limit) before the mission completed
EXIT_USAGE = 2              # bad command line or configuration
EXIT_NO_HEARTBEAT = 3       # no autopilot heartbeat
EXIT_NO_ESTIMATE = 4        # no position estimate to start from
EXIT_ESTIMATE_LOST = 5      # telemetry lost beyond telemetry_abort_s: stream stopped, autopilot failsafe
EXIT_MODE_REFUSED = 6       # the autopilot refused OFFBOARD/GUIDED or arming
EXIT_INTERRUPTED = 130      # Ctrl-C / SIGTERM: stream stopped, autopilot failsafe
