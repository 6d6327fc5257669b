"""The ``diffwam-exec`` command.

    diffwam-exec --mavlink URL [--baud N] [--config FILE] [--mission NAME] [--duration S]
    diffwam-exec --sim [--autopilot px4|ardupilot] [--transport udp|tcp] [--speedup X] [...]
    diffwam-exec --lifting-demo [--capture-time S] [--latency S]
    diffwam-exec report RECORD [--out DIR]                 figures and summary of a flight record
    diffwam-exec posehead {generate,train,evaluate,export-blocks,reproduce} ...   (see docs/POSEHEAD.md)

Exit codes are ``mavlink.exit_codes.EXIT_*`` (0 mission complete, 1 incomplete, 2 usage or
configuration error, 3 no heartbeat, 4 no estimate, 5 estimate lost, 6 mode or arming refused,
130 interrupted).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

from diffwam_exec import __version__
from diffwam_exec.mavlink.ports import free_port as _free_port

DEFAULT_MAVLINK = "udpin:127.0.0.1:14540"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="diffwam-exec",
        description="Real-time trajectory executor of DiffWAM / FastDreamer: flies a mission with proposals from "
                    "a (scripted or learned) proposal source, streaming setpoints to a PX4 or ArduPilot autopilot.",
        epilog="The pose head's tools: diffwam-exec posehead {generate,train,evaluate,export-blocks,reproduce} --help. Exit codes: 0 mission complete, 1 stopped before completion, 2 usage/config error, 3 no autopilot "
               "heartbeat, 4 no position estimate, 5 estimate lost (stream stopped), 6 mode switch or arming "
               "refused, 130 interrupted. The TOML configuration's keys are listed in the README; among them "
               "[scheduler] max_in_flight (requests in flight at once: 1..8 or \"auto\", default 1), miss_rate "
               "(the latency margin's target share of late results, default 0.05) and terminal_tail (every plan "
               "ends in its own brake to hover, default true).",
    )
    parser.add_argument("--version", action="version", version=f"diffwam-exec {__version__}")
    job = parser.add_mutually_exclusive_group()
    job.add_argument("--mavlink", metavar="URL", nargs="?", const=DEFAULT_MAVLINK,
                     help="fly on a MAVLink link: udpin:HOST:PORT (listen; PX4 SITL sends to 14540), "
                          "udpout:HOST:PORT, udp:HOST:PORT (= udpin), tcp:HOST:PORT, tcpin:HOST:PORT, or a serial "
                          f"device such as /dev/ttyACM0 with --baud (default when given alone: {DEFAULT_MAVLINK})")
    job.add_argument("--sim", action="store_true",
                     help="start the built-in simulated vehicle on loopback and fly the mission on it over MAVLink")
    job.add_argument("--lifting-demo", action="store_true",
                     help="the capture-time lifting and handoff demo (no link)")
    parser.add_argument("--baud", type=int, default=57600, help="serial baud rate (default 57600)")
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (all keys optional; see the README)")
    parser.add_argument("--mission", metavar="NAME",
                        help="built-in mission: demo (pass left of a tree, orbit it, land on a pad), pass-and-land, "
                             "square (default: the config's, else demo)")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="give up after S seconds of flight (default: 300 with --sim, none with --mavlink)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines, only the summary and errors")
    parser.add_argument("--record", metavar="PATH",
                        help="the flight record (MCAP; default runs/<sim|flight>-<UTC time>.mcap); after --sim its "
                             "figures go beside it (diffwam-exec report RECORD makes them for any record)")
    sim = parser.add_argument_group("with --sim")
    sim.add_argument("--autopilot", choices=("px4", "ardupilot"), default="px4",
                     help="what the simulated vehicle presents itself as (default px4)")
    sim.add_argument("--transport", choices=("udp", "tcp"), default="udp", help="loopback transport (default udp)")
    sim.add_argument("--speedup", type=float, default=1.0,
                     help="run the simulated vehicle and the executor this many times faster than real time")
    demo = parser.add_argument_group("with --lifting-demo")
    demo.add_argument("--capture-time", type=float, default=10.0, metavar="S",
                      help="image capture time t_n in seconds (default 10.0)")
    demo.add_argument("--latency", type=float, default=1.0, metavar="S",
                      help="proposal latency after capture in seconds (default 1.0)")
    return parser


def _error(message: str) -> int:
    print(f"diffwam-exec: error: {message}", file=sys.stderr)
    return 2


def _load(args):
    from diffwam_exec.config import ExecutorConfig, load_config
    from dataclasses import replace

    config = load_config(args.config) if args.config else ExecutorConfig()
    if args.mission:
        config = replace(config, mission=replace(config.mission, name=args.mission, stages=()))
    if args.quiet:
        config = replace(config, rates=replace(config.rates, progress_s=0.0))
    from diffwam_exec.mission.builtin import mission_stages

    mission_stages(config.mission, (0.0, 0.0, 0.0), 0.0)  # a bad mission is an error before connecting
    return config


def _record_path(args, kind: str) -> str:
    return args.record or os.path.join("runs", f"{kind}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}.mcap")


def _versions() -> dict:
    import platform

    import pymavlink

    from diffwam_exec import core

    return {"diffwam_exec": __version__, "diffwam_core": core.version(), "python": platform.python_version(),
            "pymavlink": getattr(pymavlink, "__version__", "?"), "command": " ".join(sys.argv)}


def _fly(url: str, config, clock, duration_s, record_path: str, baud: int = 57600, records: list | None = None) -> int:
    """Fly the mission over the link at ``url``; the exit code. The flight record, read back once
    at the end for the flight-quality line, is appended to ``records`` with its flight quality
    (``report.record_quality``) when given."""
    from diffwam_exec.record.flight_record import McapRecorder
    from diffwam_exec.mavlink.executor import MavlinkExecutor
    from diffwam_exec.mavlink.link import AutopilotLink

    from diffwam_exec.mavlink.signing import read_signing_key

    link_config = config.link
    key = read_signing_key(link_config.signing_key_file) if link_config.signing_key_file else None
    try:
        link = AutopilotLink(url, clock, baud=baud, signing_key=key, require_signing=link_config.require_signing,
                             allowed_ids=link_config.allowed_pairs(), repin_silence_s=link_config.telemetry_abort_s)
    except OSError as error:  # refused TCP connection, missing serial device, address in use
        print(f"error: cannot open the link {url}: {error.strerror or error}", flush=True)
        from diffwam_exec.mavlink.exit_codes import EXIT_NO_HEARTBEAT

        return EXIT_NO_HEARTBEAT
    recorder = McapRecorder(record_path, _versions())
    from functools import partial

    from diffwam_exec.mission.builtin import proposal_source

    factory = partial(proposal_source, config) if config.source.process else None
    executor = MavlinkExecutor(link, config, clock, recorder, max_duration_s=duration_s, source_factory=factory)
    previous = signal.signal(signal.SIGTERM, lambda *_: executor.stop())
    try:
        return executor.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
        link.close()
        recorder.close()
        print(f"flight record: {record_path} ({recorder.written} events)", flush=True)
        read = _print_flight_quality(record_path)
        if records is not None and read is not None:
            records.append(read)


def _print_flight_quality(record_path: str):
    """The flight-quality rows of the summary (``report.summarize``), from the record just closed;
    (the record, its flight quality), or None when it cannot be read: that is only said (the
    exit code stands)."""
    from diffwam_exec.record.flight_record import read_record
    from diffwam_exec.record.report import record_quality, summarize

    try:
        record = read_record(record_path)
        quality = record_quality(record)
        summary = summarize(record, quality)
    except (OSError, ValueError, KeyError) as error:
        print(f"flight quality: not computed ({type(error).__name__}: {error})", flush=True)
        return None
    if summary["reversals"] is None:
        return record, quality
        return
    print(f"flight quality (setpoints): {summary['near_stops']} near-stops in cruise stages, {summary['reversals']} "
          f"reversals, integral of |jerk|^2 {summary['jerk_energy']:.1f} m^2/s^5, {summary['pv_only_joins']} of "
          f"{summary['handoffs']} handoffs joined with p and v only", flush=True)
    return record, quality


def _die_with_parent() -> None:
    """In the vehicle's child process: SIGTERM when the executor dies, even by SIGKILL
    (prctl PR_SET_PDEATHSIG), so no simulated vehicle is left behind."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def _run_sim(args, config) -> int:
    from diffwam_exec.mavlink.clock import MonotonicClock

    port = _free_port()
    clock = MonotonicClock(args.speedup)
    vehicle_url, executor_url = ((f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}") if args.transport == "udp"
                                 else (f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}"))
    command = [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", vehicle_url, "--autopilot",
               args.autopilot, "--speedup", str(args.speedup), "--epoch", repr(clock.epoch_s),
               # Hovering at 2 m in the autopilot's own hold mode, as after a manual take-off.
               "--start-ned", "0,0,-2", "--start-airborne", "--start-armed",
               "--start-mode", "posctl" if args.autopilot == "px4" else "loiter"]
    vehicle = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               preexec_fn=_die_with_parent if sys.platform == "linux" else None)
    try:
        if args.transport == "tcp":
            time.sleep(0.3)  # the vehicle's server must listen before the client connects
        print(f"simulated {args.autopilot} vehicle on {vehicle_url} (pid {vehicle.pid}), executor on {executor_url}"
              + (f", {args.speedup:g}x real time" if args.speedup != 1.0 else ""), flush=True)
        duration = 300.0 if args.duration is None else args.duration
        record_path = _record_path(args, "sim")
        if config.tracking.model == "auto":  # the built-in vehicle flies the generic model, whatever its persona
            config = replace(config, tracking=replace(config.tracking, model="generic"))
        records = []
        code = _fly(executor_url, config, clock, duration, record_path, records=records)
        if not records:
            return code
        from diffwam_exec.record.report import make_figures

        record, quality = records[0]
        figures = make_figures(record, os.path.splitext(record_path)[0], quality)
        print("figures:\n" + "\n".join(f"  {path}" for path in figures), flush=True)
        return code
    finally:
        vehicle.send_signal(signal.SIGTERM)
        try:
            _, stderr = vehicle.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            vehicle.kill()
            _, stderr = vehicle.communicate()
        if vehicle.returncode not in (0, -signal.SIGTERM) and stderr:
            print(f"simulated vehicle exited with {vehicle.returncode}:\n{stderr}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["posehead"]:  # the pose head's own tools: generate, train, evaluate, export-blocks, reproduce
        from diffwam_exec.posehead.cli import main as posehead_main

        return posehead_main(argv[1:])
    if argv[:1] == ["report"]:  # figures and summary from a flight record
        from diffwam_exec.record.report import main as report_main

        return report_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.lifting_demo:
        from diffwam_exec.sim import lifting_demo
        if not (0.0 < args.latency <= args.capture_time):
            return _error("--latency must be in (0, --capture-time]")
        return lifting_demo.main(args.capture_time, args.latency)
    if not (args.sim or args.mavlink):
        build_parser().print_usage(sys.stderr)
        return _error("nothing to do; use --sim, --mavlink URL or --lifting-demo")
    if not (args.speedup > 0.0 and args.speedup < 100.0):
        return _error("--speedup must be in (0, 100)")
    if args.duration is not None and not args.duration > 0.0:
        return _error("--duration must be > 0")
    from diffwam_exec.errors import InvalidArgumentError

    try:
        config = _load(args)
        if args.sim:
            return _run_sim(args, config)
        from diffwam_exec.mavlink.clock import MonotonicClock

        return _fly(args.mavlink, config, MonotonicClock(), args.duration, _record_path(args, "flight"), args.baud)
    except InvalidArgumentError as error:
        return _error(str(error))
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    os.environ.setdefault("MAVLINK20", "1")
    sys.exit(main())
