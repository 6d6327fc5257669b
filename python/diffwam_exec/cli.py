"""The ``diffwam-exec`` command."""

from __future__ import annotations

import argparse
import sys

from diffwam_exec import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="diffwam-exec",
        description="Real-time trajectory executor of DiffWAM / FastDreamer.",
    )
    parser.add_argument("--version", action="version", version=f"diffwam-exec {__version__}")
    parser.add_argument(
        "--sim",
        action="store_true",
        help="run on the built-in simulated vehicle (for now: the capture-time lifting and handoff demo)",
    )
    parser.add_argument("--capture-time", type=float, default=10.0, metavar="S",
                        help="with --sim: image capture time t_n in seconds (default 10.0)")
    parser.add_argument("--latency", type=float, default=1.0, metavar="S",
                        help="with --sim: proposal latency after capture in seconds (default 1.0)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not args.sim:
        build_parser().print_usage(sys.stderr)
        print("diffwam-exec: error: nothing to do; use --sim (the MAVLink executor is not built yet)",
              file=sys.stderr)
        return 2
    from diffwam_exec import lifting_demo

    if not (0.0 < args.latency <= args.capture_time):
        print("diffwam-exec: error: --latency must be in (0, --capture-time]", file=sys.stderr)
        return 2
    return lifting_demo.main(args.capture_time, args.latency)


if __name__ == "__main__":
    sys.exit(main())
