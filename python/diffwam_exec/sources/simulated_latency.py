"""The simulated latency of a scripted source: a lognormal model latency split into the
inference stages, with failures and timeouts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from diffwam_exec.checks import finite, non_negative, positive, probability
from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.scheduling.latency import BACKBONE, CONDITIONING, GEOMETRY, HEAD, REWRITE, THOR_FLASH_P50_S, THOR_FLASH_P95_S

# Normal quantile at 0.95: the lognormal fit maps P50/P95 onto mu and sigma of log-latency.
_Z95 = 1.6448536269514722


@dataclass(frozen=True)
class LatencyDistribution:
    """Simulated latency of one request, split into stages, with failures and timeouts.

    The model-pipeline latency (conditioning, backbone, geometry and head; the paper's measured
    quantity, which excludes instruction rewriting, sec:efficiency) is lognormal with median
    ``p50_s`` and 95th percentile ``p95_s``: log-latency ~ N(mu, sigma^2) with mu = ln P50 and
    sigma = (ln P95 - ln P50) / z_0.95. Default: DiffWAM-Flash on AGX Thor, 1.080 s / 1.101 s.

    Split of a sampled model latency L: the head takes ``head_fraction`` of L, the rest is the
    parallel part, whose prediction branch (conditioning + backbone) is the longer one by default:
    geometry lasts ``geometry_ratio`` times the prediction branch (a ratio above 1 makes geometry
    the critical branch). Conditioning takes ``conditioning_fraction`` of the prediction branch.
    Rewriting (``rewrite_s``, a constant) comes on top of the prediction branch; it defaults to 0
    because the paper's figure excludes it. While the prediction branch is critical the latency
    is L + rewrite_s.

    Each request fails with ``failure_probability`` (full latency, no proposal) or never answers
    with ``timeout_probability``; any answer later than ``timeout_s`` is a timeout too.
    """

    p50_s: float = THOR_FLASH_P50_S
    p95_s: float = THOR_FLASH_P95_S
    head_fraction: float = 0.035
    conditioning_fraction: float = 0.1
    geometry_ratio: float = 0.55
    rewrite_s: float = 0.0
    failure_probability: float = 0.0
    timeout_probability: float = 0.0
    timeout_s: float = 2.5

    def __post_init__(self) -> None:
        p50 = positive("p50_s", self.p50_s)
        p95 = positive("p95_s", self.p95_s)
        if p95 < p50:
            raise InvalidArgumentError(f"p95_s ({p95}) must be >= p50_s ({p50})")
        for name in ("head_fraction", "conditioning_fraction"):
            value = finite(name, getattr(self, name))
            if not 0.0 <= value < 1.0:
                raise InvalidArgumentError(f"{name} must be in [0, 1), got {value}")
        positive("geometry_ratio", self.geometry_ratio)
        non_negative("rewrite_s", self.rewrite_s)
        failure = probability("failure_probability", self.failure_probability)
        timeout = probability("timeout_probability", self.timeout_probability)
        if failure + timeout > 1.0:
            raise InvalidArgumentError(f"failure + timeout probabilities exceed 1: {failure} + {timeout}")
        positive("timeout_s", self.timeout_s)

    @property
    def mu_log(self) -> float:
        """Mean of ln(model latency / 1 s)."""
        return math.log(self.p50_s)

    @property
    def sigma_log(self) -> float:
        """Standard deviation of ln(model latency / 1 s)."""
        return (math.log(self.p95_s) - math.log(self.p50_s)) / _Z95

    def stage_timings_from_normal(self, z: float) -> dict[str, float]:
        """Stage durations (s) for the model latency exp(mu + sigma z), z a standard normal draw."""
        model_s = math.exp(self.mu_log + self.sigma_log * z)
        head = self.head_fraction * model_s
        parallel = model_s - head
        if self.geometry_ratio <= 1.0:
            prediction, geometry = parallel, self.geometry_ratio * parallel
        else:
            prediction, geometry = parallel / self.geometry_ratio, parallel
        conditioning = self.conditioning_fraction * prediction
        return {
            REWRITE: self.rewrite_s,
            CONDITIONING: conditioning,
            BACKBONE: prediction - conditioning,
            GEOMETRY: geometry,
            HEAD: head,
        }

    def sample_stage_timings(self, rng: np.random.Generator) -> dict[str, float]:
        return self.stage_timings_from_normal(float(rng.standard_normal()))
