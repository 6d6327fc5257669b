"""Run by torchrun from test_distributed.py: train, then every rank saves its parameters."""

import sys
from pathlib import Path

import torch

from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.distributed import from_environment
from diffwam_exec.posehead.train import TrainConfig, train


def main(records: str, out: str) -> None:
    torch.set_num_threads(1)
    context = from_environment("cpu")
    config = TrainConfig(steps=24, batch_size=8, peak_lr=5e-3, warmup_steps=1, checkpoint_every=0, log_every=1,
                         validation_fraction=0.15, test_fraction=0.1, progress=False, device="cpu", precision="fp32")
    result = train(records, Path(out) / "run", PoseHeadConfig.flash().reduced(), config, context=context)
    torch.save({"losses": result.losses, "rank": context.rank, "world_size": context.world_size,
                "state": result.model.state_dict()}, Path(out) / f"rank{context.rank}.pt")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
