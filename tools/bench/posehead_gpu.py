#!/usr/bin/env python3
"""Pose-head latency on a GPU in BF16, the paper's protocol (sec:efficiency: 15 requests x 3
timed passes after warm-up, batch 1), printed beside the paper's head latency of 37.35 / 38.84 ms
P50/P95 (tab:baselines). Needs a CUDA build of torch; nothing here downloads anything.

    python tools/bench/posehead_gpu.py                       # DiffWAM-Flash and DiffWAM, full size, cuda, bf16
    python tools/bench/posehead_gpu.py --mode autocast       # fp32 weights under bf16 autocast instead
    python tools/bench/posehead_gpu.py --device cpu --size reduced --dtype fp32   # a check without a GPU

``--mode cast`` (default) converts weights and inputs to bfloat16 (pure BF16 inference);
``--mode autocast`` keeps float32 weights and runs the forward under ``torch.autocast``. Each
forward is bracketed by ``torch.cuda.synchronize()``. Peak device memory is reported per head.
"""

from __future__ import annotations

import argparse
import json
import sys

import torch

from diffwam_exec.posehead.benchmark import RequestInputs, measure
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.model import PoseHead

PAPER_HEAD_MS = (37.35, 38.84)
VARIANTS = {"flash": ("DiffWAM-Flash", PoseHeadConfig.flash), "diffwam": ("DiffWAM", PoseHeadConfig.diffwam)}
DTYPES = {"bf16": torch.bfloat16, "fp16": torch.float16, "fp32": torch.float32}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--variants", default="flash,diffwam")
    parser.add_argument("--size", choices=("full", "reduced"), default="full")
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--dtype", choices=sorted(DTYPES), default="bf16")
    parser.add_argument("--mode", choices=("cast", "autocast"), default="cast")
    parser.add_argument("--requests", type=int, default=15)
    parser.add_argument("--passes", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error("no CUDA device: run on a GPU machine, or pass --device cpu for a check")
    dtype = DTYPES[args.dtype]
    cuda = device.type == "cuda"
    synchronize = torch.cuda.synchronize if cuda else (lambda: None)
    if cuda:
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    rows = []
    for key in [v.strip() for v in args.variants.split(",") if v.strip()]:
        if key not in VARIANTS:
            parser.error(f"unknown variant {key!r}; choose from {sorted(VARIANTS)}")
        name, make = VARIANTS[key]
        config = make() if args.size == "full" else make().reduced()
        torch.manual_seed(0)
        model = PoseHead(config).to(device).eval()
        cast = args.mode == "cast" and dtype != torch.float32
        if cast:
            model = model.to(dtype)
        inputs = RequestInputs(config, args.requests, device, dtype if cast else torch.float32)
        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
        latency = measure(model, inputs, passes=args.passes, warmup=args.warmup, synchronize=synchronize,
                          autocast=dtype if (args.mode == "autocast" and dtype != torch.float32) else None)
        peak = torch.cuda.max_memory_allocated(device) / 2**30 if cuda else float("nan")
        rows.append({"head": name, "p50_ms": latency.p50_ms, "p95_ms": latency.p95_ms, "measurements": int(latency.samples_ms.size),
                     "peak_gib": peak, "device": torch.cuda.get_device_name(device) if cuda else "cpu",
                     "dtype": args.dtype, "mode": args.mode, "size": args.size})
        del model, inputs
        if cuda:
            torch.cuda.empty_cache()
    print("| head | device | precision | P50 ms | P95 ms | n | peak GiB |\n|---|---|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['head']} ({r['size']}) | {r['device']} | {r['dtype']} {r['mode']} | {r['p50_ms']:.2f} | "
              f"{r['p95_ms']:.2f} | {r['measurements']} | {r['peak_gib']:.2f} |")
    print(f"| paper, DiffWAM head (tab:baselines) | GPU | BF16 | {PAPER_HEAD_MS[0]:.2f} | {PAPER_HEAD_MS[1]:.2f} | 45 | |")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(rows, handle, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
