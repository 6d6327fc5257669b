#!/usr/bin/env python3
"""Fit the tracking model of Phi (a delay, then omega, zeta, acceleration lag per axis) to recorded flights.

The recording is a flight record (.mcap, as ``diffwam-exec`` writes it: the setpoints sent and
the state estimates), or an .npz with arrays ``t_s`` (n,), ``reference`` (n, 9) and ``measured``
(n, 9): p, v, a in NED of the reference flown and of the vehicle's estimated state, at the same
times.

    .venv/bin/python tools/identify_tracking_model.py runs/flight-1.mcap [runs/flight-2.mcap ...] \
        [--horizon 0.05,0.1,0.2,0.5] [--max-delay 1]

The fit (method: diffwam_exec.estimation.identification) is what ``[tracking] model = "px4"`` and
``"ardupilot"`` ship (``TrackingModel.for_autopilot``); the last lines print it as a config
section to paste under ``[tracking]`` for a vehicle of your own. Records of flights whose
setpoints led the reference (``[tracking] lead_s``, recorded) fit what the lead left: the
vehicle against the reference; the section then gives the delay behind the setpoints (the fit's
plus the lead) and that lead.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from diffwam_exec.record.flight_record import read_record
from diffwam_exec.estimation.identification import (PHI_HORIZONS_S, identify_flights, prediction_error_m, tracking_error_m,
                                         tracking_from_record)
from diffwam_exec.planning.trajectory import TrackingModel


def _horizons(text: str) -> tuple[float, ...]:
    try:
        horizons = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"horizons must be seconds separated by commas, got {text!r}") from None
    if not all(h > 0.0 for h in horizons):
        raise argparse.ArgumentTypeError(f"horizons must be > 0, got {text!r}")
    return horizons


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recordings", nargs="+", metavar="recording",
                        help="flight records (.mcap), or .npz with t_s, reference, measured; several are fitted together")
    parser.add_argument("--horizon", type=_horizons, default=PHI_HORIZONS_S, metavar="S[,S...]",
                        help="prediction horizons of the fit in seconds, pooled (default "
                             + ",".join(f"{h:g}" for h in PHI_HORIZONS_S) + ")")
    parser.add_argument("--max-delay", type=float, default=1.0, metavar="S",
                        help="largest delay of the vehicle behind its setpoints to fit (default 1; 0: no delay)")
    args = parser.parse_args(argv)
    try:
        flights = []
        leads = set()
        for path in args.recordings:
            if path.endswith(".mcap"):
                record = read_record(path)
                leads.add(_setpoint_lead_s(record))
                flights.append(tracking_from_record(record))
                error = tracking_error_m(record)
                print(f"{path}: vehicle vs setpoint: mean {error['mean_m']:.3f} m, P95 {error['p95_m']:.3f} m, "
                      f"max {error['max_m']:.3f} m")
            else:
                leads.add(0.0)
                with np.load(path) as data:
                    flights.append((data["t_s"], data["reference"], data["measured"]))
        if len(leads) > 1:
            raise ValueError(f"the flights were flown with different setpoint leads {sorted(leads)} s: fit those "
                             "of one lead together")
        (lead_s,) = leads
        fits = identify_flights(flights, args.horizon, args.max_delay)
    except (OSError, KeyError, ValueError) as error:
        print(f"identify_tracking_model: {error}", file=sys.stderr)
        return 1
    print(f"{'axis':6s} {'omega [rad/s]':>14s} {'zeta':>8s} {'lag [s]':>9s} {'residual':>9s} {'pairs':>7s}")
    for fit in fits:
        print(f"{fit.axis:6s} {fit.omega_rad_s:14.4f} {fit.zeta:8.4f} {fit.accel_lag_s:9.4f} "
              f"{fit.residual_rms:9.4f} {fit.pairs:7d}" + ("  at the fit's bounds: not determined by these "
                                                            "flights" if fit.at_bound else ""))
    if lead_s:
        print(f"delay of the vehicle behind the reference: {fits[0].delay_s:.3f} s, its setpoints sent "
              f"{lead_s:.3g} s ahead: {fits[0].delay_s + lead_s:.3f} s behind them")
    else:
        print(f"delay of the vehicle behind its setpoints: {fits[0].delay_s:.3f} s")
    # What matters to Phi is the prediction, not the parameters: compare the fit with the
    # generic loop, with and without the delay, at the horizons it is used at.
    fitted = TrackingModel.second_order([f.omega_rad_s for f in fits], [f.zeta for f in fits],
                                        [f.accel_lag_s for f in fits], delay_s=fits[0].delay_s)
    generic = TrackingModel.second_order()
    candidates = (("generic", generic.error_dynamics, 0.0), ("generic + delay", generic.error_dynamics, fitted.delay_s),
                  ("fitted", fitted.error_dynamics, fitted.delay_s))
    print("position prediction error, RMS / P95 (m):")
    print(f"{'horizon [s]':>12s}" + "".join(f"{name:>20s}" for name, _, _ in candidates))
    for horizon in sorted(set(args.horizon) | {1.0}):
        cells = [prediction_error_m(flights, A, delay, horizon) for _, A, delay in candidates]
        print(f"{horizon:12.2f}" + "".join(f"{rms:11.3f} / {p95:5.3f}" for rms, p95 in cells))
    listed = lambda name: "[" + ", ".join(f"{getattr(fit, name):.3g}" for fit in fits) + "]"  # noqa: E731
    print(f"[tracking]\nmodel = \"custom\"\nomega_rad_s = {listed('omega_rad_s')}\nzeta = {listed('zeta')}\n"
          f"accel_lag_s = {listed('accel_lag_s')}\ndelay_s = {fits[0].delay_s + lead_s:.3g}"
          + (f"\nlead_s = {lead_s:.3g}" if lead_s else ""))
    return 0


def _setpoint_lead_s(record) -> float:
    """How far ahead of the reference a recorded flight sent its setpoints (0 before leads)."""
    configs = record.on("config")
    return float(configs[0][1].get("setpoint_lead_s", 0.0)) if configs else 0.0


if __name__ == "__main__":
    sys.exit(main())
