#!/usr/bin/env python3
"""Pose-head forward latency and peak memory on the CPU, batch 1, with the paper's protocol
(sec:efficiency): 15 requests x 3 timed passes after a warm-up, P50/P95 over the 45 measurements,
for the DiffWAM-Flash (K = {0}) and DiffWAM (K = {0,1,2,3}) heads at full size (native 15x26
grid, C = 5376, about 75M parameters) on float32 features already in memory. The paper's head
latency, 37.35 / 38.84 ms P50/P95 (tab:baselines), is a GPU figure: ``tools/bench/posehead_gpu.py``.

``--baseline REV`` measures the head of an earlier commit in the same run (its ``python/`` tree
from ``git archive``), alternating with this tree's, variant by variant: before and after side
by side on the same machine state. ``--compile`` adds this tree's head under ``torch.compile``
(inductor; its compile time is reported apart). Each configuration runs in its own process, which
reports the forward's peak resident memory above what it held before the first forward
(weights and inputs), from ``VmHWM`` after resetting it (``/proc/self/clear_refs``), and the
first request's output, so that the parent checks that every configuration answers alike.

    .venv/bin/python tools/bench/bench_posehead.py                          # prints the Markdown section
    .venv/bin/python tools/bench/bench_posehead.py --baseline 1667ae7 --write   # before/after, into docs/BENCHMARKS.md
    .venv/bin/python tools/bench/bench_posehead.py --size reduced           # seconds, for a smoke check
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
VARIANTS = {"flash": "DiffWAM-Flash", "diffwam": "DiffWAM"}


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def child(args: argparse.Namespace) -> int:
    """One configuration, in this process: prints one JSON line."""
    sys.path.insert(0, str(Path(args.child) / "python"))
    import torch

    from diffwam_exec.posehead.benchmark import RequestInputs, measure
    from diffwam_exec.posehead.config import PoseHeadConfig
    from diffwam_exec.posehead.model import PoseHead

    if args.threads:
        torch.set_num_threads(args.threads)
    make = PoseHeadConfig.flash if args.variant == "flash" else PoseHeadConfig.diffwam
    config = make() if args.size == "full" else make().reduced()
    torch.manual_seed(0)
    model = PoseHead(config).eval()
    with torch.no_grad():  # the zero-initialised heads would answer "hover" whatever the rest computed
        generator = torch.Generator().manual_seed(1)
        model.heads.position.weight.copy_(0.02 * torch.randn(model.heads.position.weight.shape, generator=generator))
    inputs = RequestInputs(config, args.requests)
    compile_s = None
    if args.compile:
        model = torch.compile(model)
        started = time.perf_counter()
        with torch.inference_mode():
            model(inputs.request(0))
        compile_s = time.perf_counter() - started
    with torch.inference_mode():
        first = model(inputs.request(0)).positions_m[0, -1].tolist()
    rss_before_kb = _status_kb("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # VmHWM := VmRSS
    latency = measure(model, inputs, passes=args.passes, warmup=args.warmup)
    peak_kb = _status_kb("VmHWM")
    print(json.dumps({"samples_ms": latency.samples_ms.tolist(), "forward_peak_mb": (peak_kb - rss_before_kb) / 1024,
                      "resident_mb": rss_before_kb / 1024, "first_output": first, "compile_s": compile_s,
                      "params": sum(p.numel() for p in model.parameters()),
                      "feature_gb": inputs.request(0).features.numel() * 4 / 1e9, "threads": torch.get_num_threads(),
                      "torch": torch.__version__}))
    return 0


def _code_of(revision: str, into: Path) -> Path:
    """This repository's ``python/`` tree at ``revision``, extracted under ``into``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "python"], check=True, capture_output=True).stdout
    with tarfile.open(fileobj=__import__("io").BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def _core_library() -> str:
    """The core library this interpreter's diffwam_exec loads (the package imports it)."""
    if os.environ.get("DIFFWAM_CORE_LIBRARY"):
        return os.environ["DIFFWAM_CORE_LIBRARY"]
    from diffwam_exec import core

    return str(core._lib._name)


def _run_child(code: Path, variant: str, args: argparse.Namespace, compile_: bool = False) -> dict:
    command = [sys.executable, __file__, "--child", str(code), "--variant", variant, "--size", args.size,
               "--requests", str(args.requests), "--passes", str(args.passes), "--warmup", str(args.warmup)]
    if args.threads:
        command += ["--threads", str(args.threads)]
    if compile_:
        command.append("--compile")
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    environment["DIFFWAM_CORE_LIBRARY"] = _core_library()  # the trees are sources: no core built inside
    done = subprocess.run(command, capture_output=True, text=True, env=environment)
    if done.returncode != 0:
        raise SystemExit(f"{variant} with {code}: the measuring process failed ({done.returncode}):\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(args: argparse.Namespace, variants: list[str]) -> list[dict]:
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        configurations = [("this tree", ROOT, False)]
        if args.baseline:
            configurations.insert(0, (f"before ({args.baseline})", _code_of(args.baseline, Path(scratch)), False))
        if args.compile:
            configurations.append(("this tree, torch.compile", ROOT, True))
        for variant in variants:
            for label, code, compile_ in configurations:
                result = _run_child(code, variant, args, compile_)
                samples = np.array(result["samples_ms"])
                row = {"variant": VARIANTS[variant], "code": label, "p50_ms": float(np.percentile(samples, 50)),
                       "p95_ms": float(np.percentile(samples, 95)), "n": samples.size, **result}
                rows.append(row)
                print(f"{row['variant']}, {label}: P50 {row['p50_ms']:.1f} ms, P95 {row['p95_ms']:.1f} ms, "
                      f"forward peak {row['forward_peak_mb']:.0f} MB", file=sys.stderr, flush=True)
    return rows


def section(rows: list[dict], args: argparse.Namespace) -> str:
    table = "\n".join(
        f"| {r['variant']} | {r['code']} | {r['params']:,} | {r['feature_gb']:.2f} | {r['p50_ms']:.1f} | {r['p95_ms']:.1f} "
        f"| {r['forward_peak_mb']:.0f} | {r['n']} |" for r in rows)
    notes = []
    for variant in dict.fromkeys(r["variant"] for r in rows):
        group = [r for r in rows if r["variant"] == variant]
        base = group[0]
        spread = max(float(np.max(np.abs(np.array(r["first_output"]) - np.array(base["first_output"])))) for r in group)
        for r in group[1:]:
            notes.append(f"- {variant}, {r['code']} against {base['code']}: P50 {r['p50_ms'] / base['p50_ms']:.2f}x, "
                         f"forward peak memory {r['forward_peak_mb'] / max(base['forward_peak_mb'], 1.0):.2f}x"
                         + (f" (compiling took {r['compile_s']:.0f} s, not timed)" if r.get("compile_s") else ""))
        notes.append(f"- {variant}: the configurations' first outputs agree to {spread:.1e} m.")
    command = "tools/bench/bench_posehead.py" + ("" if args.size == "full" else f" --size {args.size}") + \
        ("" if (args.requests, args.passes) == (15, 3) else f" --requests {args.requests} --passes {args.passes}") + \
        (f" --baseline {args.baseline}" if args.baseline else "") + (" --compile" if args.compile else "")
    first = rows[0]
    return f"""## Pose-head latency on the CPU (`tools/bench/bench_posehead.py`)

Command: `.venv/bin/python {command} --write` (batch 1, {args.requests} requests x {args.passes} timed passes
after {args.warmup} warm-up requests, each forward timed alone; {args.size} size; float32; torch
{first['torch']}, {first['threads']} threads; each configuration in its own process, run one after
the other). Machine: {platform.machine()}, {os.cpu_count()} cores.
Timed: the whole head from native backbone taps (front end included) to 39 poses; not the
backbone, MoGe2 or transfers. Forward peak: resident memory above what the process held before
its first timed forward (the weights and the request's features).

| head | code | parameters | features per request (GB) | P50 ms | P95 ms | forward peak (MB) | measurements |
|---|---|---:|---:|---:|---:|---:|---:|
{table}

{chr(10).join(notes)}
- The paper's head latency is 37.35 / 38.84 ms P50/P95 on a GPU in BF16 (tab:baselines); for
  the same measurement on a GPU run `tools/bench/posehead_gpu.py`."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="flash,diffwam", help="comma-separated: flash, diffwam")
    parser.add_argument("--size", choices=("full", "reduced"), default="full")
    parser.add_argument("--requests", type=int, default=15)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    parser.add_argument("--baseline", help="a git revision whose head is measured in the same run, before this tree's")
    parser.add_argument("--compile", action="store_true", help="also this tree's head under torch.compile")
    parser.add_argument("--write", action="store_true", help="update this section of docs/BENCHMARKS.md")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--variant", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return child(args)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown or not variants:
        parser.error(f"unknown variants {unknown}; choose from {sorted(VARIANTS)}")
    body = section(run(args, variants), args)
    print(body)
    if args.write:
        sys.path.insert(0, str(Path(__file__).parent))
        from _report import write_section  # this folder's helper

        print(f"wrote {write_section('bench_posehead', body)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
