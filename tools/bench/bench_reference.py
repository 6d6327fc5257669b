#!/usr/bin/env python3
"""References and Phi from Python: the core against scipy doing the same, side by side.

Cases: one reference evaluation (p, v, a, j, yaw, yaw rate at one time), 1,000 evaluations in one
call, one Phi call, and building a reference from one 39-pose proposal. Each call is timed on
its own (time.perf_counter_ns around it, so ~0.05 us of timer cost is included), cases
interleaved in blocks so a slow phase of the machine touches them alike; median and p99 per
case. With --write the results replace the bench_reference section of docs/BENCHMARKS.md.

    .venv/bin/python tools/bench/bench_reference.py --write
"""

from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np
import scipy
from scipy.interpolate import CubicSpline
from scipy.linalg import expm

from diffwam_exec.core import Reference
from diffwam_exec.planning.trajectory import TrackingModel, phi, sample_reference

from _report import write_section  # this folder's helper (the script's directory is on sys.path)



def scipy_spline(t, p, yaw) -> CubicSpline:
    return CubicSpline(t, np.column_stack([p, np.unwrap(yaw)]), bc_type="not-a-knot")


def scipy_evaluate(spline: CubicSpline, t) -> tuple:
    return spline(t), spline(t, 1), spline(t, 2), spline(t, 3)


def scipy_phi(spline: CubicSpline, A, q, t_s, s, P, horizon):
    """The same Phi in numpy/scipy: expm per axis, Van Loan for the noise."""
    ref0 = np.concatenate([spline(t_s)[:3], spline(t_s, 1)[:3], spline(t_s, 2)[:3]])
    ref1 = np.concatenate([spline(t_s + horizon)[:3], spline(t_s + horizon, 1)[:3], spline(t_s + horizon, 2)[:3]])
    F = np.zeros((9, 9))
    Q = np.zeros((9, 9))
    for axis in range(3):
        M = np.zeros((6, 6))
        M[:3, :3], M[2, 5], M[3:, 3:] = -A[axis] * horizon, q[axis] * horizon, A[axis].T * horizon
        C = expm(M)
        Phi = C[3:, 3:].T
        index = [axis, 3 + axis, 6 + axis]
        F[np.ix_(index, index)] = Phi
        Q[np.ix_(index, index)] = Phi @ C[:3, 3:]
    return ref1 + F @ (s - ref0), F @ P @ F.T + Q


def timed(cases, calls: int, block: int) -> dict[str, np.ndarray]:
    clock = time.perf_counter_ns
    samples = {name: [] for name, _ in cases}
    for _ in range(calls // block):
        for name, call in cases:
            out = samples[name]
            for _ in range(block):
                start = clock()
                call()
                out.append(clock() - start)
    return {name: np.array(values) / 1e3 for name, values in samples.items()}  # microseconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=20000, help="timed calls per fast case (default 20000)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    t = 100.0 + np.linspace(0.0, 5.0, 39)
    p = np.cumsum(rng.normal(scale=0.5, size=(39, 3)), axis=0)
    yaw = np.angle(np.exp(1j * np.cumsum(rng.normal(scale=0.2, size=39))))
    reference = Reference.cubic_spline(t, p, yaw)
    spline = scipy_spline(t, p, yaw)
    t_one = 102.345
    t_batch = np.sort(rng.uniform(t[0], t[-1], 1000))
    model = TrackingModel.second_order()
    s = reference.evaluate(101.0)[:9] + rng.normal(scale=0.1, size=9)
    P = np.eye(9) * 0.01
    np.testing.assert_allclose(reference.evaluate_many(t_batch)[:, :3], spline(t_batch)[:, :3], atol=1e-9)
    np.testing.assert_allclose(phi(s, P, 101.0, reference, model, 101.7).s,
                               scipy_phi(spline, model.error_dynamics, model.jerk_noise_psd, 101.0, s, P, 0.7)[0], atol=1e-9)

    fast = [
        ("one evaluation: `Reference.evaluate` (14 values)", lambda: reference.evaluate(t_one)),
        ("one evaluation: `sample_reference` (typed `ReferenceSample`)", lambda: sample_reference(reference, t_one)),
        ("one evaluation: scipy `CubicSpline`, 4 derivative calls", lambda: scipy_evaluate(spline, t_one)),
    ]
    slow = [
        ("1,000 evaluations: `Reference.evaluate_many`", lambda: reference.evaluate_many(t_batch)),
        ("1,000 evaluations: scipy `CubicSpline`, 4 derivative calls", lambda: scipy_evaluate(spline, t_batch)),
        ("one Phi: `trajectory.phi` (core)", lambda: phi(s, P, 101.0, reference, model, 101.7)),
        ("one Phi: numpy/scipy (`expm`, Van Loan)", lambda: scipy_phi(spline, model.error_dynamics, model.jerk_noise_psd, 101.0, s, P, 0.7)),
        ("build from a 39-pose proposal: `Reference.cubic_spline`", lambda: Reference.cubic_spline(t, p, yaw)),
        ("build from a 39-pose proposal: scipy `CubicSpline` + `np.unwrap`", lambda: scipy_spline(t, p, yaw)),
    ]
    results = timed(fast, args.calls, 500)
    results.update(timed(slow, max(args.calls // 10, 100), 100))

    rows = []
    for name, values in results.items():
        median, p99 = np.median(values), np.percentile(values, 99)
        rows.append((name, median, p99))
        print(f"{median:10.2f} us median {p99:10.2f} us p99   {name}", flush=True)
    by_name = {name: median for name, median, _ in rows}
    single = by_name[fast[0][0]]
    typed = by_name[fast[1][0]]
    print(f"single evaluation {single:.2f} us (typed {typed:.2f} us): {100 * typed / 1e4:.3f} % of a 100 Hz tick")

    if args.write:
        table = "\n".join(f"| {name} | {median:.2f} | {p99:.2f} |" for name, median, p99 in rows)
        pairs = [(0, 2), (3, 4), (5, 6), (7, 8)]
        names = [name for name, _, _ in rows]
        ratios = "; ".join(
            f"{names[a].split(':')[0]} **{by_name[names[b]] / by_name[names[a]]:.1f}x**" for a, b in pairs
        )
        body = f"""## References and Phi (`tools/bench/bench_reference.py`)

Command: `.venv/bin/python tools/bench/bench_reference.py --write` ({args.calls} timed calls per
single-evaluation case, {max(args.calls // 10, 100)} per other case, each call timed alone, cases
interleaved). Machine: {platform.machine()}, CPython {platform.python_version()}, numpy
{np.__version__}, scipy {scipy.__version__}.

| case | median µs | p99 µs |
|---|---:|---:|
{table}

- One evaluation from Python: **{single:.2f} µs** median, **{typed:.2f} µs** as a typed sample
  (target < 5 µs): a 100 Hz loop spends {100 * typed / 1e4:.3f} % of its time there.
- Core faster than scipy, by median: {ratios}."""
        path = write_section("bench_reference", body)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
