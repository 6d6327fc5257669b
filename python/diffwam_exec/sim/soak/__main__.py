"""``python -m diffwam_exec.sim.soak``: the soak from the command line (``--help``)."""

from __future__ import annotations

import argparse
import os
import sys

import diffwam_exec.sim.soak as soak

from diffwam_exec.sim.soak.checks import RSS_SLOPE_LIMIT_MB_PER_10_MIN
from diffwam_exec.sim.soak.faults import OutageRates
from diffwam_exec.sim.soak.run import print_summary, RSS_PERIOD_S, run_soak, SoakConfig, write_outputs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m diffwam_exec.sim.soak", description=soak.__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=3600.0, metavar="S", help="simulated seconds (default 3600)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--record", metavar="PATH", help="keep the MCAP record here (default: a temporary file)")
    parser.add_argument("--out", metavar="DIR", help="rss.csv, rss.png, summary.json (default runs/soak-seed<N>)")
    parser.add_argument("--rss-period", type=float, default=RSS_PERIOD_S, metavar="S",
                        help=f"RSS sampling period, simulated s (default {RSS_PERIOD_S:g})")
    parser.add_argument("--rss-slope-limit", type=float, default=RSS_SLOPE_LIMIT_MB_PER_10_MIN, metavar="MB",
                        help=f"flat: second-half RSS slope below this, MB / 10 simulated min (default "
                             f"{RSS_SLOPE_LIMIT_MB_PER_10_MIN:g})")
    parser.add_argument("--outage-max", type=float, default=OutageRates().duration_s[1], metavar="S",
                        help="longest source outage, s (default %(default)g: past the 30 s hold, so that the "
                             "hold's extension is flown too)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args(argv)
    if not (args.duration > 0 and args.rss_period > 0 and args.outage_max >= OutageRates().duration_s[0]):
        parser.error("--duration and --rss-period must be > 0, --outage-max >= the shortest outage")
    outages = OutageRates(duration_s=(OutageRates().duration_s[0], args.outage_max))
    config = SoakConfig(args.duration, args.seed, args.rss_period, args.rss_slope_limit, outages=outages)
    report = run_soak(config, args.record, progress=not args.quiet)
    out_dir = args.out or os.path.join("runs", f"soak-seed{args.seed}")
    write_outputs(report, out_dir)
    print_summary(report)
    print(f"  outputs in {out_dir}" + (f", record {args.record}" if args.record else ""))
    return 0 if report.passed else 1


if __name__ == "__main__":
    sys.exit(main())
