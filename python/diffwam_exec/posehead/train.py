"""Training the readout (paper sec:distillation): S1 and S2 are this one loop.

S1 (navigation-aware pretraining) trains from a seeded initialisation on corpus records; S2
(geometry-guided predictive distillation) starts from the S1 checkpoint (``init_from``) on
same-rollout records of the deployed variant. Only the records and the initialisation differ.

* The blocks of ``load_blocks`` (safetensors, ``weights.load_blocks``) are loaded after the
  initialisation; the checkpoint records each block's origin and whether it was trained
  (``checkpoints.block_provenance``), and a warning names frozen blocks left at their seed.
* AdamW on the trainable parameters (the frozen blocks, ``PoseHeadConfig.frozen_blocks``, stay fixed),
  gradient clipping to ``grad_clip_norm`` (global L2 norm), learning rate: linear warm-up over
  ``warmup_steps`` to ``peak_lr`` (paper: 1e-4), then a half cosine to ``min_lr_ratio * peak_lr``
  at ``steps`` (``learning_rate_factor``).
* BF16 autocast around the forward pass where the device supports it (``precision="auto"``: CUDA
  with bf16; "bf16" forces it, also on the CPU; "fp32" never); the loss is computed in float32.
* Data: the scene-split training records (``splits.make_split``: train / validation / test by
  scene, from the records' ``split.json`` when they have one; the checkpoint stores the split),
  optionally a nested subset of
  ``train_records`` (tab:scaling), streamed by ``dataset.RecordBatches`` in a seeded order.
* Checkpoints every ``checkpoint_every`` updates and at the end (``checkpoint-NNNNNNN.pt``,
  ``last.pt``, ``final.pt``): model + configs + optimizer + scheduler + step. ``resume`` continues a
  run exactly where it stopped: same data order from the next batch, same optimizer state.
* Data-parallel with ``torchrun`` (``distributed.py``): every rank takes its share of each global
  batch of ``batch_size``; DistributedDataParallel averages the gradients; rank 0 writes
  checkpoints, ``metrics.jsonl`` and the progress bar (tqdm).
* ``metrics.jsonl``: one JSON line per logged step (loss terms, learning rate, gradient norm,
  seconds) and per validation evaluation (``evaluate.summaries``, every ``eval_every`` updates).
  The test scenes are never read here.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.checkpoints import (
    MODEL_KINDS,
    CheckpointError,
    block_provenance,
    build_model,
    config_from_dict,
    frozen_at_seed,
    initialise_from,
    model_config_of,
    read_checkpoint,
    save_checkpoint,
)
from diffwam_exec.posehead.config import LossConfig, PoseHeadConfig
from diffwam_exec.posehead.dataset import Batch, RecordBatches
from diffwam_exec.posehead.distributed import DistributedContext, from_environment, shutdown
from diffwam_exec.posehead.losses import pose_loss
from diffwam_exec.posehead.precision import autocast_context
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.posehead.splits import SplitSpec, make_split, split_spec_for
from diffwam_exec.posehead.weights import load_blocks

PRECISIONS = ("auto", "bf16", "fp32")
STAGES = ("S1", "S2")


@dataclass(frozen=True)
class TrainConfig:
    stage: str = "S1"
    model_kind: str = "posehead"
    steps: int = 20_000
    batch_size: int = 32
    """Global batch (the paper: 32), split evenly over the data-parallel ranks."""
    peak_lr: float = 1e-4
    warmup_steps: int = 1_000
    min_lr_ratio: float = 0.0
    weight_decay: float = 0.05
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip_norm: float = 1.0
    precision: str = "auto"
    device: str = "auto"
    seed: int = 0
    """Seeds the initialisation and the data order."""
    validation_fraction: float | None = None
    """Scenes for model selection (None: the records' split manifest, else 0.1)."""
    test_fraction: float | None = None
    """Scenes never used in training or selection (None: the manifest, else 0.2); ``evaluate``
    reads the split from the checkpoint."""
    train_records: int | None = None
    """Size of the nested training subset (tab:scaling); None: all training records."""
    loss: LossConfig = field(default_factory=LossConfig)
    init_from: str | None = None
    """S2: the S1 checkpoint to start from."""
    load_blocks: tuple[str, ...] = ()
    """Safetensors files of prepared blocks (``weights.load_blocks``), loaded in this order after
    the initialisation (and ``init_from``): the frozen front end and factorized blocks."""
    load_blocks_names: str | None = None
    """"module" or "provider" naming of those files (default: each file's own metadata)."""
    allow_partial_load: bool = False
    """Let a file cover only part of a block (the rest keeps its initial values)."""
    checkpoint_every: int = 1_000
    eval_every: int = 0
    """0: evaluate on the validation records only at the end."""
    eval_records: int | None = 256
    """Validation records used by the periodic evaluations (None: all); the final one uses all."""
    log_every: int = 10
    num_workers: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.stage not in STAGES:
            raise InvalidArgumentError(f"stage must be one of {STAGES}, got {self.stage!r}")
        if self.model_kind not in ("posehead", "mlp"):
            raise InvalidArgumentError(f"model_kind must be 'posehead' or 'mlp' (the mean baseline is fitted), got {self.model_kind!r}")
        if self.precision not in PRECISIONS:
            raise InvalidArgumentError(f"precision must be one of {PRECISIONS}, got {self.precision!r}")
        for name in ("steps", "batch_size", "log_every"):
            if getattr(self, name) < 1:
                raise InvalidArgumentError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "checkpoint_every", "eval_every", "num_workers"):
            if getattr(self, name) < 0:
                raise InvalidArgumentError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not (self.peak_lr > 0 and math.isfinite(self.peak_lr)):
            raise InvalidArgumentError(f"peak_lr must be > 0, got {self.peak_lr}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise InvalidArgumentError(f"min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
        if not self.grad_clip_norm > 0:
            raise InvalidArgumentError(f"grad_clip_norm must be > 0, got {self.grad_clip_norm}")
        if self.load_blocks and self.model_kind != "posehead":
            raise InvalidArgumentError("load_blocks: only the pose head has blocks to load")
        if self.stage == "S2" and self.init_from is None:
            raise InvalidArgumentError("stage S2 starts from an S1 checkpoint: set init_from")


def learning_rate_factor(step: int, config: TrainConfig) -> float:
    """Multiplier of ``peak_lr`` for update ``step`` (0-based): ``(step + 1) / warmup`` during the
    warm-up, then ``r + (1 - r) (1 + cos(pi q)) / 2`` with q the fraction of the remaining updates
    done and r = ``min_lr_ratio``."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    remaining = max(config.steps - config.warmup_steps, 1)
    progress = min((step - config.warmup_steps) / remaining, 1.0)
    return config.min_lr_ratio + (1.0 - config.min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def train_config_from_dict(values: dict[str, Any]) -> TrainConfig:
    if "held_out_fraction" in values:  # written before the three-way split: its held-out scenes are the test scenes
        values = dict(values)
        values["test_fraction"] = values.pop("held_out_fraction")
    return config_from_dict(TrainConfig, values)


@dataclass(frozen=True)
class TrainResult:
    final_checkpoint: Path
    steps: int
    losses: list[float]
    """Per-update training loss of this process's run (rank 0: averaged over the ranks)."""
    validation: dict[str, Any] | None
    """The final evaluation on the validation scenes (rank 0 only)."""
    model: nn.Module
    """The trained model (unwrapped from DistributedDataParallel)."""


class _MetricsLog:
    def __init__(self, path: Path | None) -> None:
        self.path = path

    def write(self, entry: dict[str, Any]) -> None:
        if self.path is not None:
            with self.path.open("a") as handle:
                handle.write(json.dumps(entry) + "\n")


def _checkpoint_name(step: int) -> str:
    return f"checkpoint-{step:07d}.pt"


def latest_checkpoint(out_dir: str | os.PathLike) -> Path | None:
    path = Path(out_dir) / "last.pt"
    return path if path.is_file() else None


def train(
    records: str | os.PathLike | RecordStore,
    out_dir: str | os.PathLike,
    model_config: PoseHeadConfig,
    config: TrainConfig,
    *,
    resume: str | os.PathLike | None = None,
    context: DistributedContext | None = None,
) -> TrainResult:
    """Train on ``records`` into ``out_dir``; see the module docstring. ``resume``: a checkpoint
    of this run (its model and training configs are used, ``config.steps`` may extend it)."""
    from diffwam_exec.posehead.evaluate import evaluate_model

    own_context = context is None
    context = from_environment(config.device) if context is None else context
    try:
        store = records if isinstance(records, RecordStore) else RecordStore(records)
        out = Path(out_dir)
        start_step = 0
        payload = None
        if resume is not None:
            payload = read_checkpoint(resume)
            if "step" not in payload or "train_config" not in payload:
                raise CheckpointError(f"{resume}: a model-only checkpoint cannot be resumed")
            model_config = model_config_of(payload)
            previous = train_config_from_dict(payload["train_config"])
            config = replace(previous, steps=config.steps, progress=config.progress, device=config.device,
                             num_workers=config.num_workers, checkpoint_every=config.checkpoint_every)
            start_step = int(payload["step"])
        if config.batch_size % context.world_size:
            raise InvalidArgumentError(f"batch_size {config.batch_size} is not divisible by {context.world_size} ranks")
        device = context.device(config.device)

        if payload is not None and "split" in payload:
            spec = SplitSpec.from_json(payload["split"])
        else:
            spec = split_spec_for(store, config.validation_fraction, config.test_fraction)
        split = make_split(store, spec, config.train_records, seed=config.seed)
        torch.manual_seed(config.seed)
        model = build_model(config.model_kind, model_config)
        if payload is None and config.init_from is not None:
            initialise_from(model, model_config, config.init_from)
        blocks = None
        if config.model_kind == "posehead":
            if payload is not None and "blocks" in payload:
                blocks = payload["blocks"]
            else:
                loads = [load_blocks(model, path, names=config.load_blocks_names, allow_partial=config.allow_partial_load)
                         for path in config.load_blocks]
                blocks = block_provenance(model_config, config.seed, config.init_from, loads)
            seeded = frozen_at_seed(blocks)
            if seeded and context.is_main:
                print(f"warning: the blocks {seeded} are frozen at their seeded initial weights: load prepared "
                      f"weights (--load-blocks) or train them (--unfreeze {','.join(seeded)})", file=sys.stderr)
        model.to(device)
        trainable = [p for p in model.parameters() if p.requires_grad]
        optimizer = torch.optim.AdamW(trainable, lr=config.peak_lr, betas=config.betas, weight_decay=config.weight_decay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: learning_rate_factor(step, config))
        if payload is not None:
            model.load_state_dict(payload["model"])
            try:
                optimizer.load_state_dict(payload["optimizer"])
            except ValueError as error:  # e.g. a Flash run from before its inert fusion parameters were frozen
                raise CheckpointError(f"{resume}: its optimizer state does not fit this version's trainable parameters "
                                      f"({error}); start a new run from it with --init instead") from None
            scheduler.load_state_dict(payload["scheduler"])
            torch.set_rng_state(payload["torch_rng"])
        wrapped: nn.Module = model
        if context.active:
            wrapped = nn.parallel.DistributedDataParallel(
                model, device_ids=[device.index] if device.type == "cuda" else None)

        data = RecordBatches(store, split.train, model_config, config.batch_size // context.world_size,
                             shuffle=True, seed=config.seed, start_batch=start_step,
                             rank=context.rank, world_size=context.world_size)
        loader = torch.utils.data.DataLoader(data, batch_size=None, num_workers=config.num_workers,
                                             persistent_workers=False)

        if context.is_main:
            out.mkdir(parents=True, exist_ok=True)
            (out / "config.json").write_text(json.dumps({
                "model_kind": config.model_kind, "model_config": _jsonable(model_config),
                "train_config": _jsonable(config), "records": [str(p) for p in store.paths],
                "train_records": len(split.train), "validation_records": len(split.validation),
                "test_records": len(split.test), "split": split.record(), "blocks": blocks},
                indent=2))
        log = _MetricsLog(out / "metrics.jsonl" if context.is_main else None)
        progress = _progress_bar(config, start_step, context)

        def save(step: int, name: str) -> Path:
            return save_checkpoint(out / name, kind=config.model_kind, model=model, model_config=model_config,
                                   train_config=config, optimizer=optimizer, scheduler=scheduler, step=step,
                                   blocks=blocks, split=split.record())

        def validation_summary(step: int, limit: int | None) -> dict[str, Any]:
            indices = split.validation if limit is None else split.validation[:limit]
            was_training = model.training
            summary = evaluate_model(model, store, indices, model_config, device=device, precision=config.precision)
            model.train(was_training)
            entry = {"step": step, "split": "validation", "records": len(indices), **summary.as_json()}
            log.write(entry)
            return entry

        losses: list[float] = []
        step = start_step
        model.train()
        started = time.perf_counter()
        batches = iter(loader)
        while step < config.steps:
            batch: Batch = next(batches).to(device)
            with autocast_context(device, config.precision):
                output = wrapped(batch.inputs)
            loss = pose_loss(output.rotations.float(), output.positions_m.float(), batch.teacher_rotations,
                             batch.teacher_positions_m, output.scene_scale_m.float(), config.loss)
            optimizer.zero_grad(set_to_none=True)
            loss.total.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(trainable, config.grad_clip_norm)
            learning_rate = optimizer.param_groups[0]["lr"]
            optimizer.step()
            scheduler.step()
            step += 1
            terms = context.mean(torch.stack([loss.total.detach(), loss.position.detach(), loss.rotation.detach()]))
            losses.append(float(terms[0]))
            if not math.isfinite(losses[-1]):
                raise FloatingPointError(f"training loss is {losses[-1]} at step {step}")
            if step % config.log_every == 0 or step == config.steps:
                log.write({"step": step, "split": "train", "loss": float(terms[0]), "position": float(terms[1]),
                           "rotation": float(terms[2]), "lr": learning_rate, "grad_norm": float(grad_norm),
                           "seconds": time.perf_counter() - started})
            if progress is not None:
                progress.update(1)
                progress.set_postfix(loss=f"{losses[-1]:.4g}", lr=f"{learning_rate:.2e}")
            if config.eval_every and step % config.eval_every == 0 and step < config.steps and context.is_main:
                validation_summary(step, config.eval_records)
            if context.is_main and config.checkpoint_every and step % config.checkpoint_every == 0:
                save(step, _checkpoint_name(step))
                save(step, "last.pt")
            context.barrier()
        if progress is not None:
            progress.close()
        final = out / "final.pt"
        validation = None
        if context.is_main:
            save(step, "last.pt")
            final = save(step, "final.pt")
            validation = validation_summary(step, None)
        context.barrier()
        return TrainResult(final, step, losses, validation, model)
    finally:
        if own_context:
            shutdown(context)


def _progress_bar(config: TrainConfig, start_step: int, context: DistributedContext):
    if not (config.progress and context.is_main):
        return None
    from tqdm import tqdm

    return tqdm(total=config.steps, initial=start_step, desc=f"{config.stage} {config.model_kind}", unit="step",
                file=sys.stderr, dynamic_ncols=True)


def _jsonable(config: Any) -> Any:
    import dataclasses

    return json.loads(json.dumps(dataclasses.asdict(config)))


def fit_mean_baseline(records: str | os.PathLike | RecordStore, model_config: PoseHeadConfig, out_path: str | os.PathLike,
                      spec: SplitSpec | None = None, train_records: int | None = None, seed: int = 0,
                      scale: str = "scene") -> Path:
    """Fit ``MeanTrajectory`` on the training split and save it as a model-only checkpoint."""
    from diffwam_exec.posehead.baselines import MeanTrajectory
    from diffwam_exec.posehead.dataset import evaluation_batches
    from diffwam_exec.posehead.geometry import scene_scale

    store = records if isinstance(records, RecordStore) else RecordStore(records)
    split = make_split(store, split_spec_for(store) if spec is None else spec, train_records, seed)
    rotations, positions, scales = [], [], []
    for batch in evaluation_batches(store, split.train, model_config, batch_size=64):
        rotations.append(batch.teacher_rotations)
        positions.append(batch.teacher_positions_m)
        scales.append(scene_scale(batch.inputs.geometry, model_config.scene_scale_bounds_m))
    model = MeanTrajectory(model_config, scale=scale).fit(torch.cat(rotations), torch.cat(positions), torch.cat(scales))  # type: ignore[arg-type]
    return save_checkpoint(out_path, kind="mean", model=model, model_config=model_config, split=split.record())


__all__ = ["MODEL_KINDS", "TrainConfig", "TrainResult", "fit_mean_baseline", "latest_checkpoint",
           "learning_rate_factor", "train"]
