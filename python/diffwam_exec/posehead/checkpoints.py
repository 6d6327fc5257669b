"""Checkpoints: the model with the configuration that built it, and the training state.

A checkpoint is a ``torch.save`` dict of plain values and tensors only, so it loads with
``torch.load(weights_only=True)`` (no pickled classes):

* ``format`` / ``version``
* ``model_kind``: "posehead" | "mlp" | "mean" (``build_model``)
* ``model_config``: ``PoseHeadConfig`` fields; ``train_config``: ``TrainConfig`` fields (with the
  ``LossConfig``), both as dicts
* ``model``: the state dict (frozen parameters included: they define the head too)
* ``optimizer``, ``scheduler``, ``step`` (completed updates), ``torch_rng``: what resuming needs;
  absent from a model-only checkpoint
* ``split``: the scene split it was trained with (``splits.Split.record``: fractions, salt and
  each partition's scene ids), so that ``evaluate`` tests on scenes it never saw
* ``blocks`` (pose heads trained by ``train``): per block (``config.BLOCKS``), where its weights
  started (``initial``: the seeded initialisation, a weights file or a checkpoint, with its
  sha256; a checkpoint's own record of the block as ``earlier``) and whether this run
  ``trained`` it (``block_provenance``)

``load_model`` rebuilds the model from the checkpoint alone, for evaluation or the plug-in.
``initialise_from`` is S2's start: the weights of an S1 checkpoint, whose head may retain other
schedule states (its state embeddings are matched by schedule index).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.config import LossConfig, PoseHeadConfig
from diffwam_exec.posehead.weights import file_sha256, unwrap

FORMAT_NAME = "diffwam-posehead-checkpoint"
FORMAT_VERSION = 1
MODEL_KINDS = ("posehead", "mlp", "mean")


class CheckpointError(InvalidArgumentError):
    """Not a checkpoint of this format, or one that does not fit the model asked for."""


def config_to_dict(config: Any) -> dict[str, Any]:
    return dataclasses.asdict(config)


def _tuples(value: Any) -> Any:
    return tuple(_tuples(v) for v in value) if isinstance(value, (list, tuple)) else value


def config_from_dict(cls: type, values: dict[str, Any]) -> Any:
    """Rebuild a frozen config dataclass; lists back to tuples, nested dataclasses rebuilt."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if cls is PoseHeadConfig and "freeze_front_end" in values:  # checkpoints written before frozen_blocks
        values = dict(values)
        values["frozen_blocks"] = PoseHeadConfig().frozen_blocks if values.pop("freeze_front_end") else ()
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise CheckpointError(f"{cls.__name__}: unknown fields {unknown}")
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        default = getattr(cls, name, None) if not isinstance(fields[name].default, dataclasses._MISSING_TYPE) else None
        if isinstance(value, dict) and name == "loss":
            # geodesic_margin: the linear continuation near pi that the exact formula replaced
            kwargs[name] = config_from_dict(LossConfig, {k: v for k, v in value.items() if k != "geodesic_margin"})
        elif isinstance(value, list) or isinstance(default, tuple):
            kwargs[name] = _tuples(value) if value is not None else None
        else:
            kwargs[name] = value
    return cls(**kwargs)


def build_model(kind: str, config: PoseHeadConfig) -> nn.Module:
    from diffwam_exec.posehead.baselines import MeanTrajectory, MLPReadout
    from diffwam_exec.posehead.model import PoseHead

    if kind == "posehead":
        return PoseHead(config)
    if kind == "mlp":
        return MLPReadout(config)
    if kind == "mean":
        return MeanTrajectory(config)
    raise InvalidArgumentError(f"model kind must be one of {MODEL_KINDS}, got {kind!r}")


def save_checkpoint(path: str | os.PathLike, *, kind: str, model: nn.Module, model_config: PoseHeadConfig,
                    train_config: Any | None = None, optimizer: torch.optim.Optimizer | None = None,
                    scheduler: Any | None = None, step: int | None = None, blocks: dict | None = None,
                    split: dict | None = None) -> Path:
    """Write atomically (temporary file, then rename), so an interrupted save leaves the old file."""
    payload: dict[str, Any] = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "model_kind": kind,
        "model_config": config_to_dict(model_config),
        "model": unwrap(model).state_dict(),
    }
    if blocks is not None:
        payload["blocks"] = blocks
    if split is not None:
        payload["split"] = split
    if train_config is not None:
        payload["train_config"] = config_to_dict(train_config)
    if optimizer is not None:
        payload["optimizer"] = optimizer.state_dict()
    if scheduler is not None:
        payload["scheduler"] = scheduler.state_dict()
    if step is not None:
        payload["step"] = int(step)
        payload["torch_rng"] = torch.get_rng_state()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(path.name + ".tmp")
    torch.save(payload, temporary)
    os.replace(temporary, path)
    return path


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several unrelated types for a damaged file
        raise CheckpointError(f"{path}: not a readable checkpoint ({error})") from error
    if not isinstance(payload, dict) or payload.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{path}: not a {FORMAT_NAME} file")
    if payload.get("version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')}, this reader reads {FORMAT_VERSION}")
    if payload.get("model_kind") not in MODEL_KINDS:
        raise CheckpointError(f"{path}: unknown model kind {payload.get('model_kind')!r}")
    return payload


def model_config_of(payload: dict[str, Any]) -> PoseHeadConfig:
    return config_from_dict(PoseHeadConfig, payload["model_config"])


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, str, PoseHeadConfig]:
    """(model in eval mode, kind, config) rebuilt from the checkpoint alone."""
    return model_from_payload(read_checkpoint(path), device)


def model_from_payload(payload: dict[str, Any], device: str | torch.device = "cpu") -> tuple[nn.Module, str, PoseHeadConfig]:
    """``load_model`` for a checkpoint already read (``read_checkpoint``)."""
    config = model_config_of(payload)
    model = build_model(payload["model_kind"], config)
    model.load_state_dict(payload["model"])
    if payload["model_kind"] == "mean":
        model.fitted = True  # type: ignore[attr-defined]
    return model.to(device).eval(), payload["model_kind"], config


def block_provenance(config: PoseHeadConfig, seed: int, init_from: str | os.PathLike | None = None,
                     loads: Sequence[Any] = ()) -> dict[str, dict[str, Any]]:
    """Per block: where its weights started and whether training changes it (see the module
    doc). ``loads``: the ``weights.BlockLoad`` results, in the order they were applied."""
    from diffwam_exec.posehead.config import BLOCKS

    record: dict[str, dict[str, Any]] = {
        block: {"initial": {"kind": "seed", "seed": int(seed)}, "trained": block not in config.frozen_blocks}
        for block in BLOCKS}
    if init_from is not None:
        earlier = read_checkpoint(init_from).get("blocks", {})
        digest = file_sha256(init_from)
        for block in BLOCKS:
            record[block]["initial"] = {"kind": "checkpoint", "path": str(init_from), "sha256": digest}
            if block in earlier:
                record[block]["earlier"] = earlier[block]
    for load in loads:
        for block in load.blocks:
            record[block].pop("earlier", None)
            record[block]["initial"] = {"kind": "weights", "path": load.path, "sha256": load.sha256,
                                        "left_unchanged": [n for n in load.left_unchanged if n.startswith(block + ".")]}
    return record


def frozen_at_seed(record: dict[str, dict[str, Any]]) -> list[str]:
    """The blocks that stay at their seeded initial weights (frozen and never loaded)."""
    def seeded(entry: dict[str, Any]) -> bool:
        initial = entry["initial"]
        if initial["kind"] == "checkpoint":
            return "earlier" in entry and seeded(entry["earlier"]) and not entry["earlier"].get("trained", True)
        return initial["kind"] == "seed"
    return [block for block, entry in record.items() if not entry["trained"] and seeded(entry)]


def initialise_from(model: nn.Module, config: PoseHeadConfig, path: str | os.PathLike) -> list[str]:
    """Load an earlier stage's weights into ``model`` (S1 -> S2). Every tensor must match in shape,
    except the per-state embeddings, which are copied by schedule index (a state the source did
    not retain keeps its initial value). Returns the names of the rows left at their initial value."""
    payload = read_checkpoint(path)
    source_config = model_config_of(payload)
    kind = payload["model_kind"]
    target = unwrap(model)
    expected_kind = {"PoseHead": "posehead", "MLPReadout": "mlp", "MeanTrajectory": "mean"}.get(type(target).__name__)
    if kind != expected_kind:
        raise CheckpointError(f"{path}: a {kind} checkpoint cannot initialise a {expected_kind} model")
    state = dict(payload["model"])
    own = target.state_dict()
    kept: list[str] = []
    key = "state_fusion.state_embedding"
    if key in state and key in own and source_config.schedule_indices != config.schedule_indices:
        merged = own[key].clone()
        for row, k in enumerate(config.schedule_indices):
            if k in source_config.schedule_indices:
                merged[row] = state[key][source_config.schedule_indices.index(k)]
            else:
                kept.append(f"{key}[{row}] (schedule index {k})")
        state[key] = merged
    mismatched = [name for name in own if name in state and state[name].shape != own[name].shape]
    missing = [name for name in own if name not in state]
    if mismatched or missing:
        raise CheckpointError(f"{path}: does not fit the model: shapes differ for {mismatched}, missing {missing}")
    target.load_state_dict(state, strict=True)
    return kept
