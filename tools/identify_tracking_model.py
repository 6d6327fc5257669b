#!/usr/bin/env python3
"""Fit the tracking model of Phi (omega, zeta, acceleration lag per axis) to a recorded flight.

The recording is a flight record (.mcap, as ``diffwam-exec`` writes it: the setpoints sent and
the state estimates), or an .npz with arrays ``t_s`` (n,), ``reference`` (n, 9) and ``measured``
(n, 9): p, v, a in NED of the reference flown and of the vehicle's estimated state, at the same
times.

    .venv/bin/python tools/identify_tracking_model.py runs/flight-....mcap [--horizon 0.1]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from diffwam_exec.flight_record import read_record
from diffwam_exec.identification import identify, tracking_error_m, tracking_from_record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recording", help="flight record (.mcap), or .npz with t_s, reference, measured")
    parser.add_argument("--horizon", type=float, default=0.1, metavar="S",
                        help="prediction horizon of the fit in seconds (default 0.1)")
    args = parser.parse_args(argv)
    try:
        if args.recording.endswith(".mcap"):
            record = read_record(args.recording)
            fits = identify(*tracking_from_record(record), args.horizon)
            error = tracking_error_m(record)
            print(f"vehicle vs setpoint: mean {error['mean_m']:.3f} m, P95 {error['p95_m']:.3f} m, "
                  f"max {error['max_m']:.3f} m")
        else:
            with np.load(args.recording) as data:
                fits = identify(data["t_s"], data["reference"], data["measured"], args.horizon)
    except (OSError, KeyError, ValueError) as error:
        print(f"identify_tracking_model: {error}", file=sys.stderr)
        return 1
    print(f"{'axis':6s} {'omega [rad/s]':>14s} {'zeta':>8s} {'lag [s]':>9s} {'residual':>9s} {'pairs':>7s}")
    for fit in fits:
        print(f"{fit.axis:6s} {fit.omega_rad_s:14.4f} {fit.zeta:8.4f} {fit.accel_lag_s:9.4f} "
              f"{fit.residual_rms:9.4f} {fit.pairs:7d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
