#!/usr/bin/env python3
"""The control tick over a real MAVLink link: tick work and lateness at 50 and 200 Hz.

The executor (this process) flies an endless orbit on the built-in simulated vehicle (its own
process, PX4 persona, real time) for --duration seconds per case. Cases, run one after the other
in one invocation so that they share the machine's state:

* scripted: the scripted source (answers at once, latency simulated on the clock);
* torch: each request also runs a pose-head forward pass on the CPU in the source thread
  (torch releases the GIL inside its kernels);
* python: each request also runs ~0.3 s of pure-Python work in the source thread (holds the GIL
  between the interpreter's switch points: the worst case for a thread-based source);
* python-process: the same source in its own process (``sources.process``), as the CLI runs it.

Every case runs as the executor does by default: the scheduler's actions for a tick taken after
the previous one; the loop woken ``[rates] warm_up_ms`` (1 ms) early to make the tick's sample and
frame (one core call) and send that frame to a sink socket of the link's own (the warm send),
then spinning until the tick, which sends the frame made ahead. Then, side by side with the same
scripted source (--variants): ``cold-send`` without the warm send, ``reframe`` also framing again
in the tick, ``core`` without any warm-up, ``pymavlink`` without it and with pymavlink's encoder.
And A/B flights (--ab) that alternate the default and a variant tick by tick.

Tick work = from the wake-up at the tick's time to the setpoint sent (reference sample, frame,
send), as the control thread's CPU time (time.thread_time) and as wall time (which also counts
waiting for the GIL while the receive thread parses telemetry); the decision (the scheduler's
actions for the tick: activation, timeouts, fallback) and the warm-up are measured on their own;
the estimate update (Kalman
filter, pose history, mission progress) is the receive thread's CPU time per position message.
Lateness = wake-up time minus the tick's scheduled time. The longest gap between two
setpoints sent is the stream's silence (target: below PX4's COM_OF_LOSS_T, 1 s).

    .venv/bin/python tools/bench/bench_control_tick.py --write
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

os.environ.setdefault("MAVLINK20", "1")

import numpy as np

from _report import write_section  # this folder's helper
from diffwam_exec.mavlink.clock import MonotonicClock
from diffwam_exec.config import ExecutorConfig, RatesConfig
from diffwam_exec.mavlink.executor import MavlinkExecutor
from diffwam_exec.mavlink.flight_stats import FlightStats
from diffwam_exec.mavlink.link import AutopilotLink
from diffwam_exec.mission.rewriter import ScriptedStageSource
from diffwam_exec.mission.stages import Stage
from diffwam_exec.sources import ScriptedSource
from diffwam_exec.mavlink.ports import free_port


class BusySource:
    """The scripted source plus CPU work per request: ``work()`` runs before the answer."""

    def __init__(self, work) -> None:
        self.inner = ScriptedStageSource(ScriptedSource(0))
        self.work = work
        self.busy_s: list[float] = []

    def request(self, image, t_capture_s, condition):
        t0 = time.perf_counter()
        self.work()
        self.busy_s.append(time.perf_counter() - t0)
        return self.inner.request(image, t_capture_s, condition)


def torch_work():
    import torch

    from diffwam_exec.posehead import PoseHead, PoseHeadConfig
    from diffwam_exec.posehead.synthetic import SyntheticTask

    config = PoseHeadConfig.flash().reduced()
    head = PoseHead(config).eval()
    inputs = SyntheticTask(config).sample(1, torch.Generator().manual_seed(0))[0]

    def work():
        with torch.no_grad():
            for _ in range(40):  # a few hundred ms of torch kernels
                head(inputs)

    return work


def python_work():
    def work():
        deadline = time.perf_counter() + 0.3
        x = 0
        while time.perf_counter() < deadline:
            x += 1

    return work


def busy_python_source():
    """For the process case: made in the source's own process (picklable by reference)."""
    return BusySource(python_work())


class VariantLink(AutopilotLink):
    """The link with the tick's preparation cut back, for the variants: ``reframe`` drops the
    frame made ahead (the tick frames again), ``cold_send`` skips the warm send (the tick's
    sendto is the first since the sleep). With ``alternate`` the cut applies to odd ticks only:
    an A/B within one flight, so that the host's drift falls on both arms alike."""

    def __init__(self, *args, reframe: bool = False, cold_send: bool = False, alternate: bool = False, **options):
        super().__init__(*args, **options)
        self.reframe, self.cold_send, self.alternate = reframe, cold_send, alternate
        self.cuts: list[bool] = []  # per warm-up (one per tick): whether it was cut back

    def prepare_reference_setpoint(self, t_s, reference) -> None:
        cut = not self.alternate or len(self.cuts) % 2 == 1
        self.cuts.append(cut)
        warmer = self._warmer
        if cut and self.cold_send:
            self._warmer = None
        try:
            super().prepare_reference_setpoint(t_s, reference)
        finally:
            self._warmer = warmer
        if cut and self.reframe:
            self._prepared = None


def fly(rate_hz: float, duration_s: float, source, source_factory=None, warm_up_ms: float = 1.0,
        core_frames: bool = True, **cuts) -> dict:
    clock = MonotonicClock()
    port = free_port()
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "diffwam_exec.sim.vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--autopilot",
         "px4", "--epoch", repr(clock.epoch_s), "--start-ned", "0,0,-2", "--start-airborne", "--start-armed",
         "--start-mode", "posctl"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    link = VariantLink(f"udpin:127.0.0.1:{port}", clock, core_frames=core_frames, **cuts)
    stages = [Stage("orbit", {"target_w": (6.0, 0.0, -2.0), "direction": "right"}, repetitions=1000)]
    config = ExecutorConfig(rates=RatesConfig(setpoint_hz=rate_hz, progress_s=0.0, warm_up_ms=warm_up_ms))
    executor = MavlinkExecutor(link, config, clock, source=source, stages=stages, max_duration_s=duration_s,
                               out=open(os.devnull, "w"), source_factory=source_factory)
    executor.stats = FlightStats(keep_samples=True)  # every tick's values, to pair them with the cuts
    try:
        executor.run()
    finally:
        link.close()
        vehicle.terminate()
        vehicle.wait(5.0)
    late = np.array(executor.stats.tick_lateness_s.samples[50:]) * 1e3
    work = np.array(executor.stats.tick_work_s.samples[50:]) * 1e6
    wall = np.array(executor.stats.tick_wall_s.samples[50:]) * 1e6
    estimate = np.array(executor.stats.estimate_work_s.samples[50:]) * 1e6
    warm_up = np.array(executor.stats.warm_up_work_s.samples[50:]) * 1e6
    decide = np.array(executor.stats.decide_work_s.samples[50:]) * 1e6
    return {"ticks": late.size, "work_p50_us": np.percentile(work, 50), "work_p99_us": np.percentile(work, 99),
            "wall_p50_us": np.percentile(wall, 50), "wall_p99_us": np.percentile(wall, 99),
            "warm_up_p50_us": np.percentile(warm_up, 50) if warm_up.size else 0.0,
            "decide_p50_us": np.percentile(decide, 50), "decide_p99_us": np.percentile(decide, 99),
            "estimate_p50_us": np.percentile(estimate, 50), "estimate_p99_us": np.percentile(estimate, 99),
            "late_p50_ms": np.percentile(late, 50), "late_p99_ms": np.percentile(late, 99),
            "late_p999_ms": np.percentile(late, 99.9), "late_max_ms": late.max(),
            "gap_max_ms": 1e3 * executor.stats.max_setpoint_gap_s,
            "accepted": executor.summary["outcomes"]["accepted"], "requests": executor.summary["requests"],
            "work_us": work, "cut": np.array(link.cuts[50:50 + work.size], dtype=bool)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per case (default 60)")
    parser.add_argument("--rates", default="50,200", help="setpoint rates in Hz (default 50,200)")
    parser.add_argument("--cases", default="scripted,torch,python,python-process",
                        help="sources (default all four)")
    parser.add_argument("--variants", default="cold-send,reframe,core,pymavlink",
                        help="extra runs of the scripted source beside the default (core frames, warm-up 1 ms: "
                             "the tick sends the frame made ahead, after a warm send): 'cold-send' (no warm send), "
                             "'reframe' (no warm send, the tick frames again), 'core' (no warm-up), 'pymavlink' "
                             "(pymavlink's encoder, no warm-up)")
    parser.add_argument("--ab", default="cold-send,reframe",
                        help="A/B flights at the first rate: the default on even ticks, the variant on odd ones")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()
    makers = {"scripted": lambda: ScriptedStageSource(ScriptedSource(0)),
              "torch": lambda: BusySource(torch_work()), "python": lambda: BusySource(python_work())}
    rows, ab_rows = [], []
    variants = {"cold-send": {"cold_send": True}, "reframe": {"cold_send": True, "reframe": True},
                "core": {"warm_up_ms": 0.0}, "pymavlink": {"warm_up_ms": 0.0, "core_frames": False}}

    def report(rate, label, source, result):
        busy = getattr(source, "busy_s", None)
        result["busy_ms"] = 1e3 * float(np.median(busy)) if busy else 0.0
        result.pop("work_us")
        result.pop("cut")
        rows.append((rate, label, result))
        print(f"{rate:5.0f} Hz {label:8s} " + " ".join(f"{k}={v:.3g}" for k, v in result.items()), flush=True)

    rates = [float(r) for r in args.rates.split(",")]
    for rate in rates:
        for case in args.cases.split(","):
            if case == "python-process":
                report(rate, case, None, fly(rate, args.duration, None, busy_python_source))
            else:
                source = makers[case]()
                report(rate, case, source, fly(rate, args.duration, source))
        for variant in filter(None, args.variants.split(",")):
            source = makers["scripted"]()
            report(rate, f"scripted, {variant}", source, fly(rate, args.duration, source, **variants[variant]))
    for variant in filter(None, args.ab.split(",")):
        result = fly(rates[0], args.duration, makers["scripted"](), alternate=True, **variants[variant])
        work, cut_ticks = result["work_us"], result["cut"]
        assert cut_ticks.size == work.size, "one warm-up per tick"
        default, cut = work[~cut_ticks], work[cut_ticks]
        ab_rows.append((rates[0], variant, default, cut))
        print(f"A/B {variant}: default {np.median(default):.0f} us, {variant} {np.median(cut):.0f} us", flush=True)
    table = ["| rate | source (busy per request) | ticks | tick work (CPU) P50 / P99 | tick wall P50 / P99 | "
             "decision (CPU) P50 / P99 | warm-up (CPU) P50 | estimate update (CPU) P50 / P99 | lateness P50 / P99 | "
             "P99.9 / max | longest setpoint gap | accepted / requests |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for rate, case, r in rows:
        busy = f" ({r['busy_ms']:.0f} ms)" if r["busy_ms"] else (" (300 ms)" if case == "python-process" else "")
        case = case if "," in case else f"{case}, core+warm"
        table.append(f"| {rate:.0f} Hz | {case}{busy} | {r['ticks']} | {r['work_p50_us']:.0f} / {r['work_p99_us']:.0f} µs | "
                     f"{r['wall_p50_us']:.0f} / {r['wall_p99_us']:.0f} µs | "
                     f"{r['decide_p50_us']:.0f} / {r['decide_p99_us']:.0f} µs | "
                     + (f"{r['warm_up_p50_us']:.0f} µs | " if r["warm_up_p50_us"] else "– | ") +
                     f"{r['estimate_p50_us']:.0f} / {r['estimate_p99_us']:.0f} µs | "
                     f"{r['late_p50_ms']:.3f} / {r['late_p99_ms']:.3f} ms | {r['late_p999_ms']:.2f} / "
                     f"{r['late_max_ms']:.1f} ms | {r['gap_max_ms']:.1f} ms | {r['accepted']} / {r['requests']} |")
    body = "\n".join([
        "## Control tick over MAVLink (`tools/bench/bench_control_tick.py`)", "",
        f"`.venv/bin/python tools/bench/bench_control_tick.py --duration {args.duration:g} --write`: the executor flies an "
        "endless orbit on the simulated PX4 vehicle (its own process) in real time over UDP loopback; "
        f"{args.duration:g} s per case, one case after the other in one run. Tick work runs from the wake-up at the "
        "tick's time to the setpoint sent: the sample, frame (one core call) and send (CPU time of the control "
        "thread; wall time also counts waiting for the GIL). The scheduler's actions for a tick (activation at "
        "t_h, timeouts, fallback) are taken after the previous tick's results and checks (the decision column; "
        "its P99 is the activations). *core+warm* is the executor's default: the loop also wakes 1 ms early, "
        "makes the tick's sample and frame (the warm-up column), sends that frame to a sink socket of its own on "
        "loopback (the warm send), spins until the tick, and the tick sends the frame made ahead. *cold-send* "
        "is the same without the warm send, *reframe* also makes the frame again in the tick (the previous "
        "default), *core* has no warm-up at all, *pymavlink* neither, with pymavlink's encoder. The "
        "estimate update is the receive thread's CPU time per position message; lateness is against the tick's "
        "schedule (sleep, then spin the last 0.5 ms). Judge P99; P99.9 and max include the virtual machine's own "
        "stalls.", "", *table, "",
        f"A/B within one flight ({rates[0]:.0f} Hz, scripted source, {args.duration:g} s): the default on even ticks, "
        "the variant on odd ones, so that the host's drift falls on both alike.", "",
        "| variant | ticks (default / variant) | default tick work P50 / P99 | variant tick work P50 / P99 | "
        "variant / default (P50) |",
        "|---|---|---|---|---|",
        *[f"| {v} | {d.size} / {c.size} | {np.median(d):.0f} / {np.percentile(d, 99):.0f} µs | {np.median(c):.0f} / "
          f"{np.percentile(c, 99):.0f} µs | {np.median(c) / np.median(d):.2f} |" for _, v, d, c in ab_rows]])
    print(body)
    if args.write:
        write_section("bench_control_tick", body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
