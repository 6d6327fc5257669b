"""Figures (matplotlib, Agg backend, PNG): training curves and predicted against reference
trajectories.

* ``training_curves``: from one or more runs' ``metrics.jsonl`` (``train.py``): the training loss
  (log scale) and learning rate against the update, and, where the run evaluated on held-out
  records, held-out RMSE (m) and RoE (deg) against the update.
* ``trajectory_views``: for a sample of records, one row each: the top view (x right against z
  forward, metres, capture camera frame; the camera starts at the origin looking up the page) and
  the side view (z forward against height -y, since y points down), reference in black, each
  method in its own colour, the end marked.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from diffwam_exec.errors import EmptyError, InvalidArgumentError
from diffwam_exec.posehead.evaluate import Prediction


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def read_metrics(path: str | os.PathLike) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        raise InvalidArgumentError(f"{path}: no metrics file")
    entries = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    if not entries:
        raise EmptyError(f"{path}: no entries")
    return entries


def training_curves(runs: Mapping[str, str | os.PathLike], out: str | os.PathLike) -> Path:
    """``runs``: {label: metrics.jsonl}; writes one PNG with two or four panels."""
    if not runs:
        raise EmptyError("training_curves: no runs")
    plt = _pyplot()
    logs = {label: read_metrics(path) for label, path in runs.items()}
    has_eval = any(e.get("split") in ("validation", "held_out") for entries in logs.values() for e in entries)
    figure, axes = plt.subplots(1, 4 if has_eval else 2, figsize=(16 if has_eval else 9, 3.6), squeeze=False)
    axes = axes[0]
    for label, entries in logs.items():
        train = [e for e in entries if e.get("split") == "train"]
        steps = [e["step"] for e in train]
        axes[0].plot(steps, [e["loss"] for e in train], label=label, lw=1)
        axes[1].plot(steps, [e["lr"] for e in train], label=label, lw=1)
        held = [e for e in entries if e.get("split") in ("validation", "held_out")]
        if has_eval and held:
            axes[2].plot([e["step"] for e in held], [e["rmse_m"] for e in held], "o-", label=label, ms=3)
            axes[3].plot([e["step"] for e in held], [e["roe_deg"] for e in held], "o-", label=label, ms=3)
    axes[0].set(yscale="log", xlabel="update", ylabel="training loss", title="loss")
    axes[1].set(xlabel="update", ylabel="learning rate", title="schedule")
    if has_eval:
        axes[2].set(xlabel="update", ylabel="validation RMSE (m)", title="validation RMSE")
        axes[3].set(xlabel="update", ylabel="validation RoE (deg)", title="validation RoE")
    for axis in axes:
        axis.grid(alpha=0.3)
        axis.legend(fontsize=7)
    figure.tight_layout()
    return _save(figure, out)


def trajectory_views(samples: Sequence[str], predictions: Mapping[str, Sequence[Prediction]], out: str | os.PathLike) -> Path:
    """``samples``: record ids; ``predictions``: {method: its predictions (any order, by record id)}."""
    if not samples:
        raise EmptyError("trajectory_views: no samples")
    by_method = {name: {p.metadata.record_id: p for p in preds} for name, preds in predictions.items()}
    for name, table in by_method.items():
        missing = [s for s in samples if s not in table]
        if missing:
            raise InvalidArgumentError(f"{name}: no prediction for records {missing}")
    plt = _pyplot()
    figure, axes = plt.subplots(len(samples), 2, figsize=(8, 3.2 * len(samples)), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row, record_id in enumerate(samples):
        reference = next(iter(by_method.values()))[record_id]
        meta = reference.metadata
        top, side = axes[row]
        for view, (a, b) in ((top, (0, 2)), (side, (2, 1))):
            sign = -1.0 if b == 1 else 1.0  # the side view shows height, -y
            ref = reference.reference_positions_m
            view.plot(ref[:, a], sign * ref[:, b], "k-", lw=2, label="reference")
            view.plot(ref[-1, a], sign * ref[-1, b], "ks", ms=5)
            for index, (name, table) in enumerate(by_method.items()):
                predicted = table[record_id].positions_m
                colour = colours[index % len(colours)]
                view.plot(predicted[:, a], sign * predicted[:, b], "-", color=colour, lw=1.3, label=name)
                view.plot(predicted[-1, a], sign * predicted[-1, b], "o", color=colour, ms=4)
            view.plot(0.0, 0.0, "k^", ms=6)
            view.set_aspect("equal", adjustable="datalim")
            view.grid(alpha=0.3)
        top.set(xlabel="x right (m)", ylabel="z forward (m)",
                title=f"{record_id} {meta.task} ({meta.environment}): top", )
        side.set(xlabel="z forward (m)", ylabel="height -y (m)", title="side")
        top.title.set_fontsize(8)
        side.title.set_fontsize(8)
        if row == 0:
            top.legend(fontsize=7)
    figure.tight_layout()
    return _save(figure, out)


def pick_samples(predictions: Sequence[Prediction], count: int, seed: int = 0) -> list[str]:
    """``count`` record ids, spread over the task families (round robin, seeded within a family)."""
    if count < 1:
        raise InvalidArgumentError(f"count must be >= 1, got {count}")
    rng = np.random.default_rng(seed)
    by_family: dict[str, list[str]] = {}
    for p in predictions:
        by_family.setdefault(p.metadata.family, []).append(p.metadata.record_id)
    queues = {f: [ids[i] for i in rng.permutation(len(ids))] for f, ids in sorted(by_family.items())}
    chosen: list[str] = []
    while len(chosen) < count and any(queues.values()):
        for family in list(queues):
            if queues[family] and len(chosen) < count:
                chosen.append(queues[family].pop(0))
    return chosen


def _save(figure, out: str | os.PathLike) -> Path:
    import matplotlib.pyplot as plt

    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
