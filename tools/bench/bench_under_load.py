#!/usr/bin/env python3
"""A `--sim` flight with and without a competing CPU load, with and without the control thread's
raised priority (issue 19 item 5), side by side in one run.

Each case is `diffwam-exec --sim --mission demo --speedup 1` (real time; the built-in PX4
vehicle as its own process, the proposal source in its own) with `[rates] control_priority`
``auto`` (SCHED_FIFO where permitted, else nice) or ``off``; the load is one busy Python process
per core at nice 0, started before the flight and stopped after it. Reported from each flight's
summary: waiting fraction, tick lateness P50 / P99 and the longest setpoint gap. Cases run in an
interleaved order, ``--rounds`` times; the medians are reported.

    .venv/bin/python tools/bench/bench_under_load.py --write
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

from _report import write_section  # this folder's helper

CASES = (("idle", "off"), ("idle", "auto"), ("load", "off"), ("load", "auto"))


def fly(load: bool, priority: str, duration_s: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        config = os.path.join(tmp, "flight.toml")
        with open(config, "w") as out:
            out.write(f'[rates]\ncontrol_priority = "{priority}"\n')
        hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 1)] \
            if load else []
        try:
            done = subprocess.run([sys.executable, "-m", "diffwam_exec.cli", "--sim", "--mission", "demo", "--quiet",
                                   "--speedup", "1", "--duration", str(duration_s), "--config", config,
                                   "--record", os.path.join(tmp, "flight.mcap")],
                                  capture_output=True, text=True, timeout=duration_s + 120)
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()
    out = done.stdout

    def number(pattern: str) -> list[float]:
        found = re.search(pattern, out)
        if found is None:
            raise RuntimeError(f"no {pattern!r} in the flight's output:\n{out}\n{done.stderr}")
        return [float(g) for g in found.groups()]

    p50, p99 = number(r"tick lateness P50 / P99\s+([\d.]+) / ([\d.]+) ms")
    priority_line = re.search(r"control thread: (.*)", out)
    return {"waiting_pct": number(r"waiting fraction\s+([\d.]+) %")[0], "lateness_p50_ms": p50,
            "lateness_p99_ms": p99, "gap_ms": number(r"longest setpoint gap\s+([\d.]+) ms")[0],
            "completed": re.search(r"mission completed\s+yes", out) is not None,
            "priority": priority_line.group(1).split(";")[0] if priority_line else "?"}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per flight (the demo takes ~46 s)")
    parser.add_argument("--write", action="store_true", help="write the section of docs/BENCHMARKS.md")
    args = parser.parse_args()
    results: dict[tuple[str, str], list[dict]] = {case: [] for case in CASES}
    started = time.monotonic()
    for _ in range(args.rounds):
        for case in CASES:
            results[case].append(fly(case[0] == "load", case[1], args.duration))
            print(case, results[case][-1], flush=True)
    elapsed = time.monotonic() - started
    rows = ["| CPU | control_priority | got | completed | waiting, median (max) | tick lateness P50, median | "
            "P99, median (max) | longest setpoint gap, max |", "|---|---|---|---:|---:|---:|---:|---:|"]
    for case in CASES:
        runs = results[case]
        waiting = [r["waiting_pct"] for r in runs]
        p99 = [r["lateness_p99_ms"] for r in runs]
        rows.append(f"| {'one busy process per core' if case[0] == 'load' else 'idle'} | `{case[1]}` | "
                    f"{runs[0]['priority']} | {sum(r['completed'] for r in runs)}/{len(runs)} | "
                    f"{np.median(waiting):.1f} % ({max(waiting):.1f} %) | "
                    f"{np.median([r['lateness_p50_ms'] for r in runs]):.2f} ms | "
                    f"{np.median(p99):.2f} ms ({max(p99):.2f} ms) | {max(r['gap_ms'] for r in runs):.1f} ms |")
    body = (f"## Under load: a --sim flight with a busy process on every core\n\n"
            f"`.venv/bin/python tools/bench/bench_under_load.py --write` ({args.rounds} rounds of the 4 cases "
            f"interleaved, `diffwam-exec --sim --mission demo --speedup 1`, {os.cpu_count()} cores, "
            f"{elapsed:.0f} s). The load is one `while True: pass` process per core at nice 0; `auto` raises the "
            f"control thread (SCHED_FIFO where permitted, else nice -10); the proposal source's process stays at "
            f"nice 0 (`[rates]`, README).\n\n" + "\n".join(rows))
    print(body)
    if args.write:
        print(f"wrote {write_section('under_load', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
