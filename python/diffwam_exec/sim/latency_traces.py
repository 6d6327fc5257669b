"""Random preparation-latency traces (s) for the scheduler's benchmarks and tests, and the
latency model's miss rate on one of them: stationary lognormal (the paper's pipelines by P50 and
P95), heavy-tailed (the same with Pareto stalls), and a regime change mid-flight."""

from __future__ import annotations

import numpy as np

from diffwam_exec.scheduling.latency import BACKBONE, STAGES, LatencyModel

Z95 = 1.6448536269514722  # the standard normal's 95 % quantile


def lognormal(p50_s: float, p95_s: float, n: int, seed: int) -> np.ndarray:
    """``n`` latencies with the given P50 and P95 (lognormal)."""
    sigma = np.log(p95_s / p50_s) / Z95
    return p50_s * np.exp(sigma * np.random.default_rng(seed).standard_normal(n))


def heavy_tailed(p50_s: float, p95_s: float, n: int, seed: int, stall_probability: float = 0.1,
                 stall_scale_s: float = 0.05, tail_index: float = 1.5) -> np.ndarray:
    """``lognormal`` plus, in ``stall_probability`` of the requests, a Pareto stall of scale
    ``stall_scale_s`` and tail index ``tail_index`` (infinite variance below 2)."""
    rng = np.random.default_rng(seed + 1)
    stalls = stall_scale_s * (rng.pareto(tail_index, n) + 1.0) * (rng.random(n) < stall_probability)
    return lognormal(p50_s, p95_s, n, seed) + stalls


def regime_change(before_p50_s: float, after_p50_s: float, n: int, seed: int, spread: float = 1.101 / 1.080) -> np.ndarray:
    """``n`` latencies, the first half at P50 ``before_p50_s``, the second at ``after_p50_s``, both
    with P95 / P50 = ``spread``."""
    half = n // 2
    return np.concatenate([lognormal(before_p50_s, before_p50_s * spread, half, seed),
                           lognormal(after_p50_s, after_p50_s * spread, n - half, seed + 7)])


def miss_rate(trace_s, model: LatencyModel) -> float:
    """The share of requests, one after the other, whose latency exceeded the L̂ + M the model
    gave before it: each is recorded and observed (missed or not) before the next."""
    misses = 0
    for latency_s in trace_s:
        estimate = model.estimate()
        missed = float(latency_s) > estimate.L_hat_s + estimate.margin_s
        misses += missed
        model.observe(missed)
        timings = dict.fromkeys(STAGES, 0.0)
        timings[BACKBONE] = float(latency_s)
        model.record(timings)
    return misses / len(trace_s)
