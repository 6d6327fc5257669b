"""Head latency measurement with the paper's protocol (sec:efficiency): batch 1, ``requests``
distinct requests, ``passes`` timed passes over them after a warm-up, P50/P95 over all
``requests x passes`` measurements (15 x 3 = 45 in the paper). Shared by
``tools/bench/bench_posehead.py`` (CPU) and ``tools/bench/posehead_gpu.py`` (CUDA, BF16).

What is timed: one ``PoseHead`` forward on feature tensors already on the device (front end
included, since the head consumes the backbone's native C = 5376 taps; the backbone, MoGe2 and
host-device transfers are not). Requests differ in their features (a per-request scale and sign
of one random tensor, so a full-size DiffWAM request, 4 GB of float32 features, need not be held
15 times), noise levels and geometry.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.posehead.config import PoseHeadConfig
from diffwam_exec.posehead.inputs import PoseHeadInputs


@dataclass(frozen=True)
class Latency:
    samples_ms: np.ndarray
    """(passes * requests,) milliseconds, in measurement order."""

    @property
    def p50_ms(self) -> float:
        return float(np.percentile(self.samples_ms, 50))

    @property
    def p95_ms(self) -> float:
        return float(np.percentile(self.samples_ms, 95))


class RequestInputs:
    """``requests`` batch-1 inputs for ``config`` on ``device`` in ``dtype``, made one at a time
    from one random feature tensor (see the module docstring)."""

    def __init__(self, config: PoseHeadConfig, requests: int, device: torch.device | str = "cpu",
                 dtype: torch.dtype = torch.float32, seed: int = 0) -> None:
        if requests < 1:
            raise InvalidArgumentError(f"requests must be >= 1, got {requests}")
        self.config, self.requests, self.device, self.dtype = config, requests, torch.device(device), dtype
        generator = torch.Generator().manual_seed(seed)
        c = config
        h, w = c.feature_grid_hw
        shape = (1, c.n_states, c.n_taps, c.video_slots, h, w, c.backbone_channels)
        self._base = torch.randn(shape, generator=generator).to(self.device, dtype)
        self._features = self._base.clone()
        self._anchor = torch.randn((1, c.n_states, c.n_taps, 1, h, w, c.backbone_channels), generator=generator).to(self.device, dtype)
        self._scales = 0.5 + torch.rand(requests, generator=generator)
        self._noise = torch.rand(requests, c.n_states, c.video_slots, generator=generator)
        gh, gw = c.geometry_grid_hw
        geometry = torch.zeros(requests, gh, gw, 8)
        geometry[..., 0:3] = torch.randn(requests, gh, gw, 3, generator=generator)
        geometry[..., 3:6] = torch.nn.functional.normalize(torch.randn(requests, gh, gw, 3, generator=generator), dim=-1)
        geometry[..., 6] = torch.log(1.0 + 20.0 * torch.rand(requests, gh, gw, generator=generator))
        geometry[..., 7] = 1.0
        self._geometry = geometry

    def request(self, index: int) -> PoseHeadInputs:
        sign = -1.0 if index % 2 else 1.0
        torch.mul(self._base, sign * float(self._scales[index]), out=self._features)
        return PoseHeadInputs(self._features, self._anchor,
                              self._noise[index : index + 1].to(self.device, self.dtype),
                              self._geometry[index : index + 1].to(self.device, self.dtype))

    def __iter__(self) -> Iterator[PoseHeadInputs]:
        for index in range(self.requests):
            yield self.request(index)


def measure(model: nn.Module, inputs: RequestInputs, passes: int = 3, warmup: int = 2,
            synchronize: Callable[[], None] = lambda: None, autocast: torch.dtype | None = None,
            clock: Callable[[], float] = time.perf_counter) -> Latency:
    """``warmup`` untimed requests, then ``passes`` passes over every request, each timed alone
    (``synchronize`` before reading the clock: ``torch.cuda.synchronize`` on a GPU)."""
    if passes < 1 or warmup < 0:
        raise InvalidArgumentError(f"passes must be >= 1 and warmup >= 0, got {passes}, {warmup}")
    model.eval()
    context = (lambda: torch.autocast(inputs.device.type, dtype=autocast)) if autocast is not None else None
    samples: list[float] = []

    def run(request: PoseHeadInputs) -> float:
        synchronize()
        start = clock()
        with torch.inference_mode():
            if context is None:
                model(request)
            else:
                with context():
                    model(request)
        synchronize()
        return (clock() - start) * 1e3

    for index in range(warmup):
        run(inputs.request(index % inputs.requests))
    for _ in range(passes):
        for index in range(inputs.requests):
            request = inputs.request(index)  # preparing a request is not timed
            samples.append(run(request))
    return Latency(np.array(samples))
