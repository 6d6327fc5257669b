"""Numeric precision of the pose head's forward passes: BF16 autocast where asked for or supported.

Its own module because training and evaluation both use it: in either, it made them import each
other."""

from __future__ import annotations

from contextlib import nullcontext

import torch


def autocast_context(device: torch.device, precision: str):
    """BF16 autocast for "bf16", or for "auto" on a CUDA device that supports bf16; else nothing."""
    enabled = precision == "bf16" or (
        precision == "auto" and device.type == "cuda" and torch.cuda.is_bf16_supported())
    if not enabled:
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
