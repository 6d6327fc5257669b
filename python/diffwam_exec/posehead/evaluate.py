"""Evaluating readouts on held-out records and printing the paper's tables.

``evaluate_model`` runs a model (head, MLP or mean baseline) over records and scores every
prediction with ``metrics.evaluate`` (FDE, RMSE, ADE without alignment and without the initial
pose, RoE in degrees, endpoint success at 1 m indoors / 3 m outdoors). Rotations are rebuilt in
float64 from the raw 6D output by the head's own Gram-Schmidt, so a BF16 forward pass is judged on
its rotation, not on float rounding of an orthonormal matrix.

Tables (``format_comparison``, ``format_by_family``): Markdown or aligned text, the columns of
tab:baselines (RMSE, ADE, FDE in metres, RoE in degrees) plus the endpoint success rate SR in %;
the per-family table adds the episode and valid-prediction counts.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from diffwam_exec.errors import EmptyError, InvalidArgumentError
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.dataset import Batch, evaluation_batches
from diffwam_exec.posehead.inputs import PoseHeadOutput
from diffwam_exec.posehead.metrics import OVERALL, Episode, Summary, evaluate
from diffwam_exec.posehead.records import RecordMetadata, RecordStore
from diffwam_exec.posehead.rotations import rotation_6d_to_matrix


@dataclass(frozen=True, eq=False)
class Prediction:
    metadata: RecordMetadata
    reference_positions_m: np.ndarray
    reference_rotations: np.ndarray
    positions_m: np.ndarray
    rotations: np.ndarray
    scene_scale_m: float


@dataclass(frozen=True, eq=False)
class EvaluationResult:
    summaries: dict[str, Summary]
    """{family: Summary, ..., "overall": Summary} (``metrics.evaluate``)."""
    predictions: list[Prediction]

    @property
    def overall(self) -> Summary:
        return self.summaries[OVERALL]

    def as_json(self) -> dict[str, object]:
        def row(s: Summary) -> dict[str, float | int]:
            return {"rmse_m": s.mean_rmse_m, "ade_m": s.mean_ade_m, "fde_m": s.mean_fde_m, "roe_deg": s.mean_roe_deg,
                    "success_rate": s.success_rate, "episodes": s.episodes, "valid": s.valid}

        return {**row(self.overall), "by_family": {k: row(v) for k, v in self.summaries.items() if k != OVERALL}}


def rotations_from_output(output: PoseHeadOutput) -> np.ndarray:
    """(B, 39, 3, 3) float64 rotations: the identity, then Gram-Schmidt of the raw 6D in float64."""
    future = rotation_6d_to_matrix(output.rotation_6d.detach().to(torch.float64)).cpu().numpy()
    batch = future.shape[0]
    return np.concatenate((np.broadcast_to(np.eye(3), (batch, 1, 3, 3)), future), axis=1)


def predict(model: nn.Module, batch: Batch, device: torch.device | str = "cpu", precision: str = "fp32") -> list[Prediction]:
    from diffwam_exec.posehead.precision import autocast_context

    device = torch.device(device)
    with torch.no_grad(), autocast_context(device, precision):
        output = model(batch.to(device).inputs)
    rotations = rotations_from_output(output)
    positions = output.positions_m.detach().to(torch.float64).cpu().numpy()
    scales = output.scene_scale_m.detach().to(torch.float64).cpu().numpy()
    return [
        Prediction(batch.metadata[i], batch.teacher_positions_m[i].double().numpy(),
                   batch.teacher_rotations[i].double().numpy(), positions[i], rotations[i], float(scales[i]))
        for i in range(len(batch))
    ]


def score(predictions: Sequence[Prediction]) -> EvaluationResult:
    if not predictions:
        raise EmptyError("no predictions to score")
    episodes = [Episode(p.metadata.family, p.metadata.environment, p.reference_positions_m, p.reference_rotations,
                        p.positions_m, p.rotations) for p in predictions]
    return EvaluationResult(evaluate(episodes), list(predictions))


def evaluate_checkpoint(path: str | os.PathLike, store: RecordStore, partition: str = "test", *,
                        device: torch.device | str = "cpu", precision: str = "fp32",
                        batch_size: int = 32) -> tuple[list[int], EvaluationResult]:
    """(record indices, result) of the checkpoint at ``path`` on ``partition`` of ``store``: "test",
    "validation" or "train" by the split the checkpoint was trained with
    (``splits.split_from_checkpoint``, which refuses scenes it trained on), or "all"."""
    from diffwam_exec.posehead.checkpoints import model_from_payload, read_checkpoint
    from diffwam_exec.posehead.splits import split_from_checkpoint

    payload = read_checkpoint(path)
    if partition == "all":
        indices = list(range(len(store)))
    elif partition in ("test", "validation", "train"):
        indices = getattr(split_from_checkpoint(store, payload, str(path)), partition)
    else:
        raise InvalidArgumentError(f"partition must be test, validation, train or all, got {partition!r}")
    model, _, config = model_from_payload(payload, device)
    return indices, evaluate_model(model, store, indices, config, device=device, precision=precision,
                                   batch_size=batch_size)


def evaluate_model(model: nn.Module, store: RecordStore, indices: Sequence[int], config: PoseHeadConfig, *,
                   device: torch.device | str = "cpu", precision: str = "fp32", batch_size: int = 32) -> EvaluationResult:
    """Predict every record of ``indices`` (model in eval mode) and score the predictions."""
    model.eval()
    predictions: list[Prediction] = []
    for batch in evaluation_batches(store, indices, config, batch_size):
        predictions.extend(predict(model, batch, device, precision))
    return score(predictions)


# --------------------------------------------------------------------------------------------
# Tables

COLUMNS = ("RMSE (m)", "ADE (m)", "FDE (m)", "RoE (deg)", "SR (%)")


def _cells(summary: Summary) -> list[str]:
    def number(value: float, digits: int) -> str:
        return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"

    return [number(summary.mean_rmse_m, 4), number(summary.mean_ade_m, 4), number(summary.mean_fde_m, 4),
            number(summary.mean_roe_deg, 3), f"{100.0 * summary.success_rate:.1f}"]


def _render(header: Sequence[str], rows: Iterable[Sequence[str]], markdown: bool) -> str:
    rows = [list(r) for r in rows]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(str(x)) for x in column) for column in zip(header, *rows)]
    fmt = lambda r: "  ".join(str(x).ljust(w) if i == 0 else str(x).rjust(w) for i, (x, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt(header), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows])


def format_comparison(results: Mapping[str, EvaluationResult], markdown: bool = True) -> str:
    """One row per method, overall metrics (tab:baselines' columns plus SR)."""
    return _render(["Method", *COLUMNS], ([name, *_cells(r.overall)] for name, r in results.items()), markdown)


def format_by_family(result: EvaluationResult, markdown: bool = True) -> str:
    """One row per task family, then the overall row, with episode and valid counts."""
    families = [k for k in result.summaries if k != OVERALL] + [OVERALL]
    rows = ([family, str(result.summaries[family].episodes), str(result.summaries[family].valid),
             *_cells(result.summaries[family])] for family in families)
    return _render(["Family", "Episodes", "Valid", *COLUMNS], rows, markdown)
