"""Sizes and constants of the DiffWAM pose head (paper sec:predictive_features, sec:architecture,
sec:distillation). Every size is a field; the defaults are the paper's full-size DiffWAM head.

DiffWAM and DiffWAM-Flash are two configurations of one model class: they differ only in the
retained zero-based schedule indices K ({0, 1, 2, 3} versus {0}).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from diffwam_exec.errors import InvalidArgumentError

GEOMETRY_CHANNELS = 8
"""signed-log XYZ (3), unit normal (3), log depth (1), validity (1): see ``geometry.py``."""


BLOCKS = ("front_end", "state_fusion", "factorized", "grid_motion", "memory_pool", "geometry_encoder",
          "decoder", "heads")
"""The pose head's blocks (its top-level modules, in data-flow order): the units that weights are
saved, loaded and frozen by."""


@dataclass(frozen=True)
class PoseHeadConfig:
    """Architecture sizes. Defaults: full-size DiffWAM at the native 15x26 backbone grid."""

    schedule_indices: tuple[int, ...] = (0, 1, 2, 3)
    """Retained zero-based denoising schedule indices K (DiffWAM {0,1,2,3}, Flash {0})."""
    dit_blocks: tuple[int, ...] = (15, 25, 35)
    """Zero-based DiT block taps; only their count L enters the model (one norm+projection each)."""
    backbone_channels: int = 5376
    video_slots: int = 39
    feature_grid_hw: tuple[int, int] = (15, 26)
    geometry_grid_hw: tuple[int, int] = (8, 14)
    d_model: int = 512
    n_heads: int = 8
    d_ffn: int = 2048
    factorized_blocks: int = 4
    temporal_lags: tuple[int, ...] = (1, 4)
    """Grid-Motion reference slots u - lag, clamped at 0 (eq:grid_motion_temporal)."""
    pool_tokens_per_slot: int = 8
    decoder_blocks: int = 8
    future_poses: int = 38
    horizon_s: float = 5.0
    noise_embedding_dim: int = 256
    fourier_frequencies: tuple[float, ...] = (1.0, 2.0, 4.0)
    coordinate_clip: float = 20.0
    scene_scale_bounds_m: tuple[float, float] = (0.1, 100.0)
    gate_init: float = 0.1
    frozen_blocks: tuple[str, ...] = ("front_end", "factorized")
    """Blocks (``BLOCKS``) held fixed in training: by default the per-tap norms/projections, fusion
    logits and factorized blocks, which the paper freezes because they come from the prepared
    video-feature interface (load them with ``weights.load_blocks``); () trains every block."""

    def __post_init__(self) -> None:
        positive = {
            "backbone_channels": self.backbone_channels,
            "video_slots": self.video_slots,
            "d_model": self.d_model,
            "n_heads": self.n_heads,
            "d_ffn": self.d_ffn,
            "pool_tokens_per_slot": self.pool_tokens_per_slot,
            "decoder_blocks": self.decoder_blocks,
            "future_poses": self.future_poses,
            "noise_embedding_dim": self.noise_embedding_dim,
        }
        for name, value in positive.items():
            if value < 1:
                raise InvalidArgumentError(f"PoseHeadConfig.{name} must be >= 1, got {value}")
        if self.factorized_blocks < 0:
            raise InvalidArgumentError(f"PoseHeadConfig.factorized_blocks must be >= 0, got {self.factorized_blocks}")
        if not self.schedule_indices or len(set(self.schedule_indices)) != len(self.schedule_indices):
            raise InvalidArgumentError(f"schedule_indices must be non-empty and distinct, got {self.schedule_indices}")
        if min(self.schedule_indices) < 0:
            raise InvalidArgumentError(f"schedule_indices are zero-based, got {self.schedule_indices}")
        if not self.dit_blocks:
            raise InvalidArgumentError("dit_blocks must name at least one DiT block")
        if self.d_model % self.n_heads:
            raise InvalidArgumentError(f"d_model ({self.d_model}) must be divisible by n_heads ({self.n_heads})")
        if self.noise_embedding_dim % 2:
            raise InvalidArgumentError(f"noise_embedding_dim must be even, got {self.noise_embedding_dim}")
        if self.video_slots != self.future_poses + 1:
            # Slot u carries the predictive state of pose u (slot 0 = the capture frame).
            raise InvalidArgumentError(
                f"video_slots ({self.video_slots}) must equal future_poses + 1 ({self.future_poses + 1})"
            )
        for name, hw in (("feature_grid_hw", self.feature_grid_hw), ("geometry_grid_hw", self.geometry_grid_hw)):
            if len(hw) != 2 or min(hw) < 1:
                raise InvalidArgumentError(f"{name} must be (H, W) with H, W >= 1, got {hw}")
        unknown = [name for name in self.frozen_blocks if name not in BLOCKS]
        if unknown or len(set(self.frozen_blocks)) != len(self.frozen_blocks):
            raise InvalidArgumentError(f"frozen_blocks must be distinct names of {BLOCKS}, got {self.frozen_blocks}")
        if not self.temporal_lags or min(self.temporal_lags) < 1:
            raise InvalidArgumentError(f"temporal_lags must be positive slot offsets, got {self.temporal_lags}")
        low, high = self.scene_scale_bounds_m
        if not 0 < low < high:
            raise InvalidArgumentError(f"scene_scale_bounds_m must satisfy 0 < low < high, got {self.scene_scale_bounds_m}")
        if not self.horizon_s > 0:
            raise InvalidArgumentError(f"horizon_s must be positive, got {self.horizon_s}")

    @property
    def n_states(self) -> int:
        return len(self.schedule_indices)

    @property
    def n_taps(self) -> int:
        return len(self.dit_blocks)

    @property
    def n_poses(self) -> int:
        """Poses in a proposal: the identity then ``future_poses`` predictions."""
        return self.future_poses + 1

    @property
    def memory_tokens(self) -> int:
        return self.video_slots * self.pool_tokens_per_slot

    @property
    def feature_cells(self) -> int:
        return self.feature_grid_hw[0] * self.feature_grid_hw[1]

    @property
    def geometry_cells(self) -> int:
        return self.geometry_grid_hw[0] * self.geometry_grid_hw[1]

    @classmethod
    def diffwam(cls, **overrides: object) -> "PoseHeadConfig":
        """Full-size DiffWAM: four backbone evaluations, K = {0, 1, 2, 3}."""
        return cls(**overrides)  # type: ignore[arg-type]

    @classmethod
    def flash(cls, **overrides: object) -> "PoseHeadConfig":
        """Full-size DiffWAM-Flash: one backbone evaluation, K = {0}."""
        return cls(**{"schedule_indices": (0,), **overrides})  # type: ignore[arg-type]

    def reduced(self, **overrides: object) -> "PoseHeadConfig":
        """The same variant (same K, taps, 39 slots, 38 poses, lags) at a CPU-sized width and grid."""
        small: dict[str, object] = {
            "backbone_channels": 24,
            "feature_grid_hw": (3, 4),
            "geometry_grid_hw": (2, 3),
            "d_model": 32,
            "n_heads": 4,
            "d_ffn": 64,
            "factorized_blocks": 1,
            "pool_tokens_per_slot": 2,
            "decoder_blocks": 2,
            "noise_embedding_dim": 16,
        }
        small.update(overrides)
        return replace(self, **small)  # type: ignore[arg-type]


ROBUST_PENALTIES = ("huber", "l2", "l1")


@dataclass(frozen=True)
class LossConfig:
    """eq:training_objective. Defaults: ``rho`` = Huber with threshold ``huber_delta`` on
    s0-normalised errors, lambda_R = 0.03 (the paper's selected recipe). The other fields are the
    loss axes of tab:simple_loss_pilot: the penalty, and whether position errors are divided by
    sg(s0) ("depth-normalised") or taken in metres ("unnormalised")."""

    rotation_weight: float = 0.03
    """lambda_R (paper's selected recipe)."""
    huber_delta: float = 0.1
    """In units of the scene scale s0 (metres when not depth-normalised): quadratic below, linear above."""
    rho: str = "huber"
    """Position penalty: "huber" (delta = ``huber_delta``), "l2" (r^2 / 2) or "l1" (|r|)."""
    depth_normalised: bool = True
    """Divide position residuals by sg(s0) (eq:position_objective); False: residuals in metres."""

    def __post_init__(self) -> None:
        if not self.rotation_weight >= 0:
            raise InvalidArgumentError(f"rotation_weight must be >= 0, got {self.rotation_weight}")
        if not self.huber_delta > 0:
            raise InvalidArgumentError(f"huber_delta must be > 0, got {self.huber_delta}")
        if self.rho not in ROBUST_PENALTIES:
            raise InvalidArgumentError(f"rho must be one of {ROBUST_PENALTIES}, got {self.rho!r}")


@dataclass(frozen=True)
class TeacherConfig:
    """eq:diffwam_teacher_depth_validity: a depth pair is valid when finite, with
    ``metric_depth_bounds_m[0] < D_metric < metric_depth_bounds_m[1]`` and ``D_pi3 > 0``."""

    metric_depth_bounds_m: tuple[float, float] = field(default=(0.5, 30.0))

    def __post_init__(self) -> None:
        low, high = self.metric_depth_bounds_m
        if not 0 <= low < high:
            raise InvalidArgumentError(f"metric_depth_bounds_m must satisfy 0 <= low < high, got {self.metric_depth_bounds_m}")
