"""The scripted source: ``MANEUVERS`` answered with a simulated latency, failures, timeouts and
optional model-like imperfections (``Imperfections``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffwam_exec.checks import finite, non_negative, positive
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.sources.contract import (
    CLIMB_M,
    DOWN_C,
    STATUS_FAILED,
    STATUS_OK,
    STATUS_TIMEOUT,
    Condition,
    ProposalResult,
    inference_critical_path_s,
)
from diffwam_exec.sources.maneuvers import _smootherstep, level_frame, maneuver_poses, nominal_target_c
from diffwam_exec.sources.proposal import Proposal, check_time_offsets, default_time_offsets
from diffwam_exec.sources.simulated_latency import LatencyDistribution

ALTITUDE_RECOVERY_S = 2.0
"""How long (s) the scripted source's level maneuvers take to close ``CLIMB_M``."""

_HOLDS_ALTITUDE = frozenset({"forward", "lateral", "rotate_in_place", "forward_turn", "orbit", "half_orbit",
                             "s_shape", "pass_object"})
"""The maneuvers that fly level at the cruise altitude (``CLIMB_M`` applies to them)."""


@dataclass(frozen=True)
class Imperfections:
    """Model-like errors added to scripted proposals; all zero by default (perfect proposals).

    ``noise_std_m``: per-proposal smooth translation error, zero at k = 0; its per-axis standard
    deviation at the horizon end is ``noise_std_m`` (e_k = sigma (a u + b sin(pi u)), u = delta_k /
    horizon, a and b standard normal 3-vectors drawn per proposal). ``scale_bias``: multiplies all
    translations (a metric-scale error). ``disagreement_m``: each request displaces the target by
    this distance in a random horizontal direction (camera x-z plane), independently per request,
    so consecutive proposals disagree about where the target is; a maneuver without a target has
    its path bent by a displacement growing linearly to this distance at the horizon end.
    """

    noise_std_m: float = 0.0
    scale_bias: float = 1.0
    disagreement_m: float = 0.0

    def __post_init__(self) -> None:
        non_negative("noise_std_m", self.noise_std_m)
        positive("scale_bias", self.scale_bias)
        non_negative("disagreement_m", self.disagreement_m)

    @classmethod
    def mild(cls) -> Imperfections:
        """Errors of a model whose consecutive proposals mostly agree: 0.1 m noise, 3 % scale,
        0.15 m target disagreement."""
        return cls(noise_std_m=0.1, scale_bias=1.03, disagreement_m=0.15)

    @classmethod
    def model_like(cls) -> Imperfections:
        """Errors of the order DiffWAM shows (trajectory RMSE about 0.35 m on DiffWAM-1000)."""
        return cls(noise_std_m=0.25, scale_bias=1.08, disagreement_m=0.5)


class ScriptedSource:
    """Closed-form maneuvers (``MANEUVERS``) answered with a simulated latency.

    Every request draws, in this fixed order, from the seeded generator: the outcome, the latency,
    the disagreement direction and the noise, whatever the outcome or maneuver, so a given seed
    and request sequence always gives the same results. The image is ignored.
    """

    def __init__(
        self,
        seed: int = 0,
        latency: LatencyDistribution | None = None,
        imperfections: Imperfections | None = None,
        delta_s: np.ndarray | None = None,
    ) -> None:
        self._rng = np.random.default_rng(seed)
        self.latency = LatencyDistribution() if latency is None else latency
        self.imperfections = Imperfections() if imperfections is None else imperfections
        self.delta_s = default_time_offsets() if delta_s is None else np.array(delta_s, dtype=np.float64)
        check_time_offsets(self.delta_s, self.delta_s.shape[0])
        self.delta_s.setflags(write=False)

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        t_capture_s = finite("t_capture_s", t_capture_s)
        if not isinstance(condition, Condition):
            raise InvalidArgumentError(f"condition must be a Condition, got {type(condition).__name__}")
        outcome = self._rng.random()
        timings = self.latency.sample_stage_timings(self._rng)
        heading = self._rng.uniform(0.0, 2.0 * math.pi)
        noise = self._rng.standard_normal((2, 3))

        poses = self._poses(condition, heading, noise)  # bad parameters raise even for a failed draw
        latency_s = inference_critical_path_s(timings)
        timeout_s = self.latency.timeout_s
        if outcome < self.latency.timeout_probability:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, timeout_s, error="no answer (simulated timeout)")
        if latency_s > timeout_s:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, timeout_s,
                                  error=f"answer after {latency_s:.3f} s > timeout {timeout_s} s")
        if outcome < self.latency.timeout_probability + self.latency.failure_probability:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, latency_s, timings,
                                  error="no usable proposal (simulated model failure)")
        return ProposalResult(STATUS_OK, Proposal(poses, self.delta_s), t_capture_s, latency_s, timings)

    def _poses(self, condition: Condition, heading_rad: float, noise: np.ndarray) -> np.ndarray:
        """The maneuver in the capture camera frame: composed (with the imperfections) in the
        camera's level frame G when the condition says where gravity is, then expressed in C."""
        imperfect = self.imperfections
        params = dict(condition.params)
        R_c_g = level_frame(params.pop(DOWN_C)) if DOWN_C in params else np.eye(3)
        climb_m = float(params.pop(CLIMB_M, 0.0)) if condition.maneuver in _HOLDS_ALTITUDE else 0.0
        params.pop(CLIMB_M, None)
        level = Condition(condition.maneuver, params, condition.mission_id, condition.stage_index)
        shift_g = imperfect.disagreement_m * np.array([math.sin(heading_rad), 0.0, math.cos(heading_rad)])
        target_g = nominal_target_c(level)
        if target_g is not None:
            target_g = R_c_g.T @ target_g + shift_g
        poses = maneuver_poses(level.maneuver, level.params, self.delta_s, target_g)
        u = (self.delta_s / self.delta_s[-1])[:, None]
        translation = poses[:, :3, 3] * imperfect.scale_bias
        if target_g is None:
            translation += u * shift_g
        translation += imperfect.noise_std_m * (u * noise[0] + np.sin(np.pi * u) * noise[1])
        # Back to the cruise altitude within ALTITUDE_RECOVERY_S (G's y is down): soon enough that
        # the part flown before the next handoff already corrects most of it.
        translation[:, 1] -= climb_m * _smootherstep(self.delta_s / ALTITUDE_RECOVERY_S)
        # C0_T_Ck = C_T_G . G0_T_Gk . G_T_C: the camera keeps its tilt against its level frame.
        poses[:, :3, 3] = translation @ R_c_g.T
        poses[:, :3, :3] = R_c_g @ poses[:, :3, :3] @ R_c_g.T
        return poses
