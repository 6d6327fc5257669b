"""The pose head as a proposal source (paper sec:method_inference, sec:direct).

``PoseHeadSource`` is a ``diffwam_exec.sources.ProposalSource``: for each request it runs a
feature provider (the frozen video backbone, ``inputs.FeatureProvider``) and a geometry provider
(MoGe2 or a depth sensor, ``inputs.GeometryProvider``) concurrently, then the head, and returns
the 39 poses ``Cn_T_Ck`` in the capture camera frame (RDF, metres; the identity first) with their
time offsets and the measured per-stage timings. It is ``inference.ParallelProposalPipeline``
with these stages:

    rewrite       Condition -> instruction text (``describe_condition`` unless one is given;
                  the paper's shared-weight prompt rewriting is external)
    conditioning  passes the instruction through (the provider conditions its own backbone)
    backbone      feature_provider.predictive_state(image, instruction) -> (Z, A_0, noise levels)
    geometry      geometry_provider.geometry_grid(image) -> (H_g, W_g, 8), on a worker thread
    head          ``inference.pose_head_callable(model)``, once both branches are ready

The video backbone and MoGe2 are not part of this package; ``RecordedFeatureProvider`` and
``RecordedGeometryProvider`` replay the tensors of record shards instead, keyed by record id
(the request's ``image`` is the record id), for offline evaluation and demonstrations.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.scheduling.inference import ParallelProposalPipeline, pose_head_callable
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.dataset import check_layout
from diffwam_exec.posehead.inputs import FeatureProvider, GeometryProvider
from diffwam_exec.posehead.records import RecordStore
from diffwam_exec.sources import CLIMB_M, DOWN_C, Condition, ProposalResult


def describe_condition(condition: Condition) -> str:
    """A plain instruction text from a ``Condition``: its ``instruction`` parameter when it has
    one, else the maneuver and its parameters (``orbit direction=left radius_m=3``)."""
    text = condition.params.get("instruction")
    if isinstance(text, str) and text:
        return text
    words = [condition.maneuver.replace("_", " ")]
    for key in sorted(condition.params):
        if key in (DOWN_C, CLIMB_M):  # what the image shows (horizon, ground), not words of the instruction
            continue
        value = condition.params[key]
        if isinstance(value, tuple):
            value = "(" + ", ".join(f"{v:g}" for v in value) + ")"
        elif isinstance(value, float):
            value = f"{value:g}"
        words.append(f"{key}={value}")
    return " ".join(words)


class _RecordedProvider:
    def __init__(self, records: RecordStore | str | os.PathLike, config: PoseHeadConfig) -> None:
        self.store = records if isinstance(records, RecordStore) else RecordStore(records)
        check_layout(self.store, config)
        self.config = config

    def _index(self, image: object) -> int:
        if not isinstance(image, str):
            raise InvalidArgumentError(f"a recorded provider's image is a record id (str), got {type(image).__name__}")
        return self.store.index_of(image)

    def _tensors(self, image: object) -> dict[str, torch.Tensor]:
        return self.store.tensors(self._index(image), self.config.schedule_indices, self.config.dit_blocks)


class RecordedFeatureProvider(_RecordedProvider):
    """``FeatureProvider`` replaying the record ``image`` (a record id) at the head's states and taps."""

    def predictive_state(self, image_rgb: object, instruction: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        row = self._tensors(image_rgb)
        return row["features"], row["anchor"], row["noise_levels"]


class RecordedGeometryProvider(_RecordedProvider):
    """``GeometryProvider`` replaying the first-frame grid G_0 of the record ``image``."""

    def geometry_grid(self, image_rgb: object) -> np.ndarray:
        return self._tensors(image_rgb)["geometry"].numpy()


class PoseHeadSource:
    """A ``ProposalSource`` running providers and head in wall-clock time (see the module docstring).

    ``timeout_s``: a request with no proposal after that many seconds from launch is a timeout
    result. The model is put in eval mode. ``close()`` (or a ``with`` block) stops the worker.
    """

    def __init__(
        self,
        model: nn.Module,
        feature_provider: FeatureProvider,
        geometry_provider: GeometryProvider,
        *,
        rewrite: Callable[[Condition], str] = describe_condition,
        timeout_s: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        config = getattr(model, "config", None)
        if not isinstance(config, PoseHeadConfig):
            raise InvalidArgumentError("model must be a pose-head readout with a PoseHeadConfig (.config)")
        if not callable(getattr(feature_provider, "predictive_state", None)):
            raise InvalidArgumentError("feature_provider must have predictive_state(image, instruction)")
        if not callable(getattr(geometry_provider, "geometry_grid", None)):
            raise InvalidArgumentError("geometry_provider must have geometry_grid(image)")
        if not callable(rewrite):
            raise InvalidArgumentError("rewrite must be callable")
        self.model = model.eval()
        self.config = config
        self.feature_provider = feature_provider
        self.geometry_provider = geometry_provider
        self._pipeline = ParallelProposalPipeline(
            rewrite=lambda image, condition: rewrite(condition),
            condition_stage=lambda instruction: instruction,
            backbone=lambda image, instruction: feature_provider.predictive_state(image, instruction),
            geometry=geometry_provider.geometry_grid,
            head=pose_head_callable(model),
            timeout_s=timeout_s,
            clock=clock,
            n_poses=config.n_poses,
        )

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, feature_provider: FeatureProvider,
                        geometry_provider: GeometryProvider, *, device: str = "cpu", **options: object) -> "PoseHeadSource":
        from diffwam_exec.posehead.checkpoints import load_model

        model, _, _ = load_model(path, device)
        return cls(model, feature_provider, geometry_provider, **options)  # type: ignore[arg-type]

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        return self._pipeline.request(image, t_capture_s, condition)

    def close(self) -> None:
        self._pipeline.close()

    def __enter__(self) -> "PoseHeadSource":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
