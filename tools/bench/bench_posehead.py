#!/usr/bin/env python3
"""Pose-head forward latency on the CPU, batch 1, with the paper's protocol (sec:efficiency):
15 requests x 3 timed passes after a warm-up, P50/P95 over the 45 measurements, for the
DiffWAM-Flash (K = {0}) and DiffWAM (K = {0,1,2,3}) heads at full size (native 15x26 grid,
C = 5376, about 75M parameters) on float32 features already in memory. The paper's head latency,
37.35 / 38.84 ms P50/P95 (tab:baselines), is a GPU figure: ``tools/bench/posehead_gpu.py``.

    .venv/bin/python tools/bench/bench_posehead.py                 # prints the Markdown section
    .venv/bin/python tools/bench/bench_posehead.py --write         # and writes it to docs/BENCHMARKS.md
    .venv/bin/python tools/bench/bench_posehead.py --size reduced  # seconds, for a smoke check
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import torch

from diffwam_exec.posehead.benchmark import RequestInputs, measure
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.model import PoseHead

VARIANTS = {"flash": ("DiffWAM-Flash", PoseHeadConfig.flash), "diffwam": ("DiffWAM", PoseHeadConfig.diffwam)}


def run(variants: list[str], size: str, requests: int, passes: int, warmup: int) -> list[dict]:
    rows = []
    for key in variants:
        name, make = VARIANTS[key]
        config = make() if size == "full" else make().reduced()
        torch.manual_seed(0)
        model = PoseHead(config).eval()
        inputs = RequestInputs(config, requests)
        started = time.perf_counter()
        latency = measure(model, inputs, passes=passes, warmup=warmup)
        feature_bytes = inputs.request(0).features.numel() * 4
        rows.append({"name": name, "p50_ms": latency.p50_ms, "p95_ms": latency.p95_ms, "n": latency.samples_ms.size,
                     "params": sum(p.numel() for p in model.parameters()), "feature_gb": feature_bytes / 1e9,
                     "wall_s": time.perf_counter() - started})
        print(f"{name}: P50 {latency.p50_ms:.1f} ms, P95 {latency.p95_ms:.1f} ms over {latency.samples_ms.size}", file=sys.stderr, flush=True)
        del model, inputs
    return rows


def section(rows: list[dict], args: argparse.Namespace) -> str:
    table = "\n".join(f"| {r['name']} | {r['params']:,} | {r['feature_gb']:.2f} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} | {r['n']} |"
                      for r in rows)
    ratio = ""
    if len(rows) == 2:
        ratio = f"\n- DiffWAM / DiffWAM-Flash P50: {rows[1]['p50_ms'] / rows[0]['p50_ms']:.2f}x (the front end reads 4x the features)."
    command = "tools/bench/bench_posehead.py" + ("" if args.size == "full" else f" --size {args.size}") + \
        ("" if (args.requests, args.passes) == (15, 3) else f" --requests {args.requests} --passes {args.passes}")
    return f"""## Pose-head latency on the CPU (`tools/bench/bench_posehead.py`)

Command: `.venv/bin/python {command} --write` (batch 1, {args.requests} requests x {args.passes} timed passes
after {args.warmup} warm-up requests, each forward timed alone; {args.size} size; float32; torch
{torch.__version__}, {torch.get_num_threads()} threads). Machine: {platform.machine()}, {os.cpu_count()} cores.
Timed: the whole head from native backbone taps (front end included) to 39 poses; not the
backbone, MoGe2 or transfers.

| head | parameters | features per request (GB) | P50 ms | P95 ms | measurements |
|---|---:|---:|---:|---:|---:|
{table}

- The paper's head latency is 37.35 / 38.84 ms P50/P95 on a GPU in BF16 (tab:baselines); for
  the same measurement on a GPU run `tools/bench/posehead_gpu.py`.{ratio}"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="flash,diffwam", help="comma-separated: flash, diffwam")
    parser.add_argument("--size", choices=("full", "reduced"), default="full")
    parser.add_argument("--requests", type=int, default=15)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--write", action="store_true", help="update this section of docs/BENCHMARKS.md")
    args = parser.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        parser.error(f"unknown variants {unknown}; choose from {sorted(VARIANTS)}")
    if args.threads:
        torch.set_num_threads(args.threads)
    body = section(run(variants, args.size, args.requests, args.passes, args.warmup), args)
    print(body)
    if args.write:
        from _report import write_section  # this folder's helper (the script's directory is on sys.path)

        print(f"wrote {write_section('bench_posehead', body)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
