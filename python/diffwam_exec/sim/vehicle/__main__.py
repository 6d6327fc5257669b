"""``python -m diffwam_exec.sim.vehicle``: the simulated vehicle as a process (``--help``)."""

from __future__ import annotations

import argparse
import math
import signal
import sys
import threading
from typing import Optional

from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.mavlink.signing import read_signing_key
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sim.vehicle.config import AUTOPILOTS, VehicleConfig
from diffwam_exec.sim.vehicle.endpoint import SimulatedVehicle


def _ned(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected N,E,D in metres, got {text!r}")
    try:
        return tuple(float(v) for v in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N,E,D in metres, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    defaults = VehicleConfig()
    parser = argparse.ArgumentParser(
        prog="python -m diffwam_exec.sim.vehicle",
        description="A simulated multirotor that speaks MAVLink 2 like PX4 or ArduCopter. Runs until SIGTERM or "
                    "SIGINT (or --duration). Prints one 'ready' line on stdout once the link is open.")
    parser.add_argument("--connect", default="udpout:127.0.0.1:14540",
                        help="pymavlink connection string: udpout:HOST:PORT (send to the executor's udpin), "
                             "tcpin:HOST:PORT (TCP server), ... (default %(default)s)")
    parser.add_argument("--autopilot", choices=AUTOPILOTS, default="px4", help="persona (default %(default)s)")
    parser.add_argument("--speedup", type=float, default=1.0, help="clock speed-up over real time (default 1)")
    parser.add_argument("--epoch", type=float, default=None,
                        help="time.monotonic() seconds at which the clock reads 0 (default: now); give the "
                             "executor the same value to share the clock")
    parser.add_argument("--boot-time", type=float, default=None,
                        help="clock time (s) that time-since-boot counts from (default: the clock time at start)")
    parser.add_argument("--duration", type=float, default=None, help="exit after this many clock seconds")
    parser.add_argument("--start-ned", type=_ned, default=defaults.start_ned, metavar="N,E,D",
                        help="start position in metres NED (default 0,0,0: home, on the ground)")
    parser.add_argument("--start-yaw", type=float, default=defaults.start_yaw_rad, help="start yaw (rad)")
    parser.add_argument("--start-airborne", action="store_true", help="start hovering at --start-ned (z < 0)")
    parser.add_argument("--start-armed", action="store_true")
    parser.add_argument("--start-mode", default=None,
                        help="start mode (px4: posctl, offboard, loiter, land; ardupilot: stabilize, guided, "
                             "loiter, land)")
    parser.add_argument("--position-rate", type=float, default=defaults.local_position_rate_hz,
                        help="LOCAL_POSITION_NED rate, Hz (default %(default)s)")
    parser.add_argument("--attitude-rate", type=float, default=defaults.attitude_quaternion_rate_hz,
                        help="ATTITUDE_QUATERNION rate, Hz (default %(default)s)")
    parser.add_argument("--odometry-rate", type=float, default=defaults.odometry_rate_hz,
                        help="ODOMETRY rate, Hz, PX4 only (default %(default)s)")
    parser.add_argument("--camera-rate", type=float, default=defaults.camera_rate_hz,
                        help="CAMERA_TRIGGER (frame) rate, Hz (default %(default)s)")
    parser.add_argument("--latency", type=float, default=defaults.latency_s,
                        help="setpoint latency, s (default %(default)s)")
    parser.add_argument("--position-noise", type=float, default=defaults.position_noise_m,
                        help="telemetry position noise sigma, m (default %(default)s)")
    parser.add_argument("--velocity-noise", type=float, default=defaults.velocity_noise_m_s,
                        help="telemetry velocity noise sigma, m/s (default %(default)s)")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="noise seed (default %(default)s)")
    parser.add_argument("--tilt", action="store_true", help="report roll/pitch from the acceleration")
    parser.add_argument("--position-reset", metavar="T,DN,DE,DD",
                        help="simulate an EKF reset at vehicle time T (s): the local frame moves by (DN, DE, DD) m")
    parser.add_argument("--home-down", type=float, default=None, metavar="M",
                        help="answer HOME_POSITION with NED down M (a home altitude off the ground at 0, as a "
                             "barometer drifts); default: no HOME_POSITION")
    parser.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key file (64 hex characters)")
    parser.add_argument("--require-signing", action="store_true", help="with --signing-key: drop unsigned messages")
    parser.add_argument("--offboard-loss-timeout", type=float, default=defaults.offboard_loss_timeout_s,
                        help="PX4 COM_OF_LOSS_T, s (default %(default)s)")
    parser.add_argument("--guided-timeout", type=float, default=defaults.guided_timeout_s,
                        help="ArduCopter GUID_TIMEOUT, s (default %(default)s)")
    parser.add_argument("--auto-disarm", type=float, default=defaults.auto_disarm_s,
                        help="disarm this long after touchdown, s (default %(default)s)")
    parser.add_argument("--ekf-settling", type=float, default=defaults.ekf_settling_s, metavar="S",
                        help="refuse arming and OFFBOARD/GUIDED 'for now' for S s after boot (default %(default)s)")
    parser.add_argument("--ack-in-progress", type=float, default=defaults.ack_in_progress_s, metavar="S",
                        help="acknowledge arming, mode switches and take-off IN_PROGRESS, the result S s later "
                             "(default %(default)s: at once)")
    return parser


def _position_reset(text: Optional[str]) -> dict:
    """``--position-reset T,DN,DE,DD`` as VehicleConfig keywords."""
    if text is None:
        return {}
    try:
        t, *delta = (float(x) for x in text.split(","))
    except ValueError:
        raise InvalidArgumentError(f"--position-reset must be T,DN,DE,DD (numbers), got {text!r}") from None
    if len(delta) != 3 or not all(math.isfinite(x) for x in (t, *delta)):
        raise InvalidArgumentError(f"--position-reset must be T,DN,DE,DD (finite numbers), got {text!r}")
    return {"position_reset_at_s": t, "position_reset_ned": tuple(delta)}


def main(argv: Optional[list[str]] = None) -> int:
    """Run the simulated vehicle as a process. Exit status 0 after SIGTERM/SIGINT or --duration,
    2 for bad arguments, 1 when the link cannot be opened."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        clock = MonotonicClock(speedup=args.speedup, epoch_s=args.epoch, spin_s=0.0)
        config = VehicleConfig(
            start_ned=args.start_ned, start_yaw_rad=args.start_yaw, start_airborne=args.start_airborne,
            start_armed=args.start_armed, start_mode=args.start_mode, boot_time_s=args.boot_time,
            local_position_rate_hz=args.position_rate, attitude_quaternion_rate_hz=args.attitude_rate,
            odometry_rate_hz=args.odometry_rate, camera_rate_hz=args.camera_rate, latency_s=args.latency,
            position_noise_m=args.position_noise, velocity_noise_m_s=args.velocity_noise, seed=args.seed,
            tilt=args.tilt, offboard_loss_timeout_s=args.offboard_loss_timeout,
            **_position_reset(args.position_reset), home_down_m=args.home_down,
            guided_timeout_s=args.guided_timeout, auto_disarm_s=args.auto_disarm,
            ekf_settling_s=args.ekf_settling, ack_in_progress_s=args.ack_in_progress,
            signing_key=read_signing_key(args.signing_key) if args.signing_key else None,
            require_signing=args.require_signing)
        if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
            raise InvalidArgumentError(f"--duration must be > 0, got {args.duration}")
        vehicle = SimulatedVehicle(args.connect, args.autopilot, clock, config)
    except InvalidArgumentError as error:
        print(f"sim_vehicle: error: {error}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as error:
        print(f"sim_vehicle: cannot open {args.connect}: {error}", file=sys.stderr)
        return 1

    def on_signal(signum, _frame) -> None:
        vehicle.stop()

    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, on_signal)
    if args.duration is not None:
        deadline_s = clock.now_s() + args.duration
        timer = threading.Thread(target=lambda: (clock.sleep_until(deadline_s), vehicle.stop()), daemon=True)
        timer.start()
    print(f"sim_vehicle ready: {args.autopilot} on {args.connect} (speedup {clock.speedup:g}, "
          f"epoch {clock.epoch_s:.6f})", flush=True)
    vehicle.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
