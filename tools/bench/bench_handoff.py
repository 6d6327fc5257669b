#!/usr/bin/env python3
"""Handoff planning and the transition QP, from Python.

1. Full handoff planning (Phi, progress alignment, ruckig bounds, candidate QPs in the core,
   assembly, validation) on a straight-then-arc scenario: median and p99 of single calls.
2. The transition QP on identical matrices: the core's dense solver against OSQP, both called
   from Python: OSQP building and solving a new problem (scipy sparse matrices, setup, solve) and
   OSQP re-solving after setup (warm start). One axis (8 coefficients, 6 equalities, |v| |a| |j|
   at 20 samples) and three axes stacked (24 coefficients, 18 equalities), as in the issue.

    .venv/bin/python tools/bench/bench_handoff.py --write
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
import osqp
import scipy.linalg
import scipy.sparse as sp

from diffwam_exec import core
from diffwam_exec.planning.handoff import plan_handoff
from diffwam_exec.planning.handoff_config import HandoffConfig
from diffwam_exec.planning.trajectory import TrackingModel, reference_from_lifted_proposal

from _report import write_section  # this folder's helper (the script's directory is on sys.path)

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "python"))
from handoff_scenario import T_HANDOFF, scenario, settings_for  # noqa: E402  (the tests' scenario)

OSQP_SETTINGS = dict(eps_abs=1e-9, eps_rel=1e-9, polishing=True, max_iter=200000, verbose=False)


def timed(call, n: int) -> np.ndarray:
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        start = clock()
        call()
        out[i] = clock() - start
    return out / 1e3  # microseconds


def stacked(qps: list[core.TransitionQp]) -> core.TransitionQp:
    return core.TransitionQp(scipy.linalg.block_diag(*[q.P for q in qps]), np.concatenate([q.q for q in qps]),
                             scipy.linalg.block_diag(*[q.A_eq for q in qps]), np.concatenate([q.b_eq for q in qps]),
                             scipy.linalg.block_diag(*[q.A_in for q in qps]), np.concatenate([q.l_in for q in qps]),
                             np.concatenate([q.u_in for q in qps]))


def osqp_build_and_solve(qp: core.TransitionQp):
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix(np.triu(qp.P)), qp.q, sp.csc_matrix(np.vstack([qp.A_eq, qp.A_in])),
                 np.concatenate([qp.b_eq, qp.l_in]), np.concatenate([qp.b_eq, qp.u_in]), **OSQP_SETTINGS)
    return solver, solver.solve(raise_error=False)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=300, help="timed calls per case (default 300)")
    parser.add_argument("--write", action="store_true", help="update docs/BENCHMARKS.md")
    args = parser.parse_args()

    committed, lifted, estimate = scenario()
    model = TrackingModel.second_order()
    config = HandoffConfig()
    plan = plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, model, config)
    assert plan.accepted, plan.detail

    proposal = reference_from_lifted_proposal(lifted).shifted(plan.timing_shift_s)
    settings = settings_for()
    axis_qps = [core.transition_qp(committed, proposal, T_HANDOFF, plan.transition_duration_s, settings, axis)
                for axis in range(4)]
    problems = {"one axis (north)": axis_qps[0], "three axes stacked": stacked(axis_qps[:3])}

    rows = []
    handoff = timed(lambda: plan_handoff(committed, 1, 1, lifted, T_HANDOFF, estimate, model, config), args.runs)
    rows.append(("full handoff planning (`handoff.plan_handoff`)", np.median(handoff), np.percentile(handoff, 99)))
    ratios = []
    for name, qp in problems.items():
        x, info = core.qp_solve(qp.P, qp.q, qp.A_eq, qp.b_eq, qp.A_in, qp.l_in, qp.u_in)
        solver, reference = osqp_build_and_solve(qp)
        assert reference.info.status == "solved", reference.info.status
        objective_gap = abs(0.5 * x @ qp.P @ x + qp.q @ x - reference.info.obj_val) / max(1.0, abs(reference.info.obj_val))
        ours = timed(lambda: core.qp_solve(qp.P, qp.q, qp.A_eq, qp.b_eq, qp.A_in, qp.l_in, qp.u_in), args.runs)
        build = timed(lambda: osqp_build_and_solve(qp), args.runs)
        warm = timed(lambda: solver.solve(raise_error=False), args.runs)
        n = qp.P.shape[0]
        label = f"{name}: {n} variables, {qp.A_eq.shape[0]} equalities, {qp.A_in.shape[0]} bound rows"
        rows += [(f"QP {label}: core `qp_solve`", np.median(ours), np.percentile(ours, 99)),
                 (f"QP {label}: OSQP build and solve", np.median(build), np.percentile(build, 99)),
                 (f"QP {label}: OSQP warm re-solve", np.median(warm), np.percentile(warm, 99))]
        ratios.append((name, np.median(build) / np.median(ours), np.median(warm) / np.median(ours), objective_gap,
                       info.max_violation))

    for name, median, p99 in rows:
        print(f"{median:10.1f} us median {p99:10.1f} us p99   {name}")
    for name, build_ratio, warm_ratio, gap, violation in ratios:
        print(f"{name}: core {build_ratio:.1f}x faster than OSQP build+solve, {warm_ratio:.1f}x than its warm "
              f"re-solve; objective gap {gap:.1e}, core constraint residual {violation:.1e}")

    if args.write:
        table = "\n".join(f"| {name} | {median:.1f} | {p99:.1f} |" for name, median, p99 in rows)
        lines = "\n".join(f"- {name}: the core is **{b:.1f}x** faster than OSQP's build-and-solve (target ≥ 10x) and "
                          f"**{w:.1f}x** faster than its warm re-solve (target ≥ 2x); objectives agree to {gap:.1e} "
                          f"(relative), the core's constraint residual is {v:.1e}." for name, b, w, gap, v in ratios)
        body = f"""## Handoff planning and the transition QP (`tools/bench/bench_handoff.py`)

Command: `.venv/bin/python tools/bench/bench_handoff.py --write` ({args.runs} timed calls per case,
one process). Machine: {platform.machine()}, CPython {platform.python_version()}, numpy {np.__version__},
OSQP {osqp.__version__} (eps 1e-9, polishing). Scenario: the tests' straight flight at 3 m/s with an
arc proposal, handoff 1 s after capture; {plan.candidates_tried} candidate QPs per planning.

| case | median µs | p99 µs |
|---|---:|---:|
{table}

- Full handoff planning: **{rows[0][1] / 1e3:.2f} ms** median, **{rows[0][2] / 1e3:.2f} ms** p99 (target p99 < 2 ms).
{lines}"""
        path = write_section("bench_handoff", body)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
