"""Data-parallel context: one process per device, as ``torchrun`` starts them.

``torchrun --nproc-per-node N -m diffwam_exec.posehead.cli train ...`` sets ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; ``from_environment`` reads
them and joins the process group (NCCL on CUDA, gloo on CPU). Without them training runs in one
process. Each rank reads its share of every global batch (``dataset.RecordBatches``) and
DistributedDataParallel averages the gradients, so N ranks with per-rank batch B/N take the same
steps as one process with batch B (up to float rounding).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from diffwam_exec.errors import InvalidArgumentError


@dataclass(frozen=True)
class DistributedContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    """None: a single process, no process group."""

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    def device(self, requested: str) -> torch.device:
        """``auto``: this rank's CUDA device when there is one, else the CPU."""
        if requested == "auto":
            return torch.device(f"cuda:{self.local_rank}" if torch.cuda.is_available() else "cpu")
        device = torch.device(requested)
        if device.type == "cuda" and device.index is None:
            device = torch.device(f"cuda:{self.local_rank}")
        return device

    def mean(self, value: torch.Tensor) -> torch.Tensor:
        """The mean of ``value`` over the ranks (itself in one process)."""
        if not self.active:
            return value
        value = value.detach().clone()
        dist.all_reduce(value, op=dist.ReduceOp.SUM)
        return value / self.world_size

    def barrier(self) -> None:
        if self.active:
            dist.barrier()


def from_environment(device: str = "auto") -> DistributedContext:
    """Join the process group described by torchrun's variables; a single process without them."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistributedContext()
    try:
        rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", os.environ["RANK"]))
    except KeyError as error:
        raise InvalidArgumentError(f"WORLD_SIZE={world_size} but {error.args[0]} is not set (start with torchrun)") from None
    use_cuda = torch.cuda.is_available() and device != "cpu"
    backend = "nccl" if use_cuda else "gloo"
    if use_cuda:
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
    return DistributedContext(rank, world_size, local_rank, backend)


def shutdown(context: DistributedContext) -> None:
    if context.active and dist.is_initialized():
        dist.destroy_process_group()
