"""Parallel proposal inference in wall-clock time (paper sec:direct, "Parallel proposal inference").

``ParallelProposalPipeline`` is a ``sources.ProposalSource`` built from five injected stage
callables, so a real model plugs in and tests use fakes:

    rewrite(image, condition) -> prompt               T_rewrite        (eq:prompt_rewrite)
    condition_stage(prompt) -> conditioning           T_video condition
    backbone(image, conditioning) -> features         T_video DiT (+ feature transfer)
    geometry(image) -> geometry                       T_MoGe2 (+ geometry transfer)
    head(features, geometry) -> Proposal              T_head

The geometry branch starts at launch on a worker thread, because MoGe2 does not depend on the
rewritten condition; rewrite -> conditioning -> backbone run on the calling thread meanwhile, and
the head runs once both branches are ready (eq:predictive_branch_latency,
eq:geometry_branch_latency, eq:criticalpath). Unlike the simulated sources, this one really runs
and measures: ``latency_s`` is the wall time from launch to the proposal.

Stage timings partition the request's timeline, measured with one monotonic clock on both
threads: the prediction stages are consecutive from launch (the cost of handing geometry to its
thread is charged to rewrite), geometry lasts from launch to its result (thread hand-off and any
wait for the worker included: that is when the branch is ready), and head lasts from the later
branch being ready to the proposal (the wake-up of the calling thread included). Hence
``sources.inference_critical_path_s(stage_timings_s) == latency_s`` by construction, as
``ProposalResult`` requires.

Hung stages: Python cannot kill a thread. A geometry call that outlives ``timeout_s`` keeps running
on the worker, its result is discarded, and later requests' geometry calls queue behind it (one
worker: a model on an accelerator gains nothing from overlapping its own calls), so they time out
too until it returns. A hung stage on the calling thread blocks ``request`` itself. The executor
copes through the scheduler's request timeout (``SchedulerConfig.request_timeout_s``): a request
without a result by then is closed as unfinished and the fallback deadline still holds; recovering
from a permanently hung model means restarting the process that hosts it.
"""

from __future__ import annotations

import concurrent.futures
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from diffwam_exec.errors import InvalidArgumentError, NonFiniteError
from diffwam_exec.scheduling.latency import BACKBONE, CONDITIONING, GEOMETRY, HEAD, REWRITE
from diffwam_exec.sources.proposal import DIFFWAM_POSE_COUNT, Proposal
from diffwam_exec.sources import (
    STATUS_FAILED,
    STATUS_OK,
    STATUS_TIMEOUT,
    Condition,
    ProposalResult,
)

if TYPE_CHECKING:
    from diffwam_exec.posehead.model import PoseHead

Clock = Callable[[], float]
"""A monotonic clock in seconds, safe to call from any thread."""


class PipelineClosedError(RuntimeError):
    """``request`` on a pipeline whose worker thread was shut down by ``close``."""


class StageError(RuntimeError):
    """A stage raised; ``stage`` names it (one of ``sources.SOURCE_STAGES``)."""

    def __init__(self, stage: str, cause: Exception) -> None:
        super().__init__(f"{stage} stage raised {type(cause).__name__}: {cause}")
        self.stage = stage


def _run_stage(stage: str, function: Callable[..., Any], *args: object) -> Any:
    try:
        return function(*args)
    except Exception as exc:  # a model's failure is a result, not a crash of the executor
        raise StageError(stage, exc) from exc


class ParallelProposalPipeline:
    """A ``ProposalSource`` that runs the geometry branch concurrently with the prediction branch.

    ``timeout_s`` (optional, seconds from launch): a request with no proposal by then is a
    ``"timeout"`` result. The geometry branch is waited for only until the deadline; the calling
    thread's stages cannot be interrupted, so if they overrun it the late answer is a timeout too
    (as ``ScriptedSource`` treats answers later than its timeout). ``clock``: monotonic seconds,
    default ``time.perf_counter``. ``n_poses``: the proposal length the head must return.

    A stage that raises gives a ``"failed"`` result with the error text and no stage timings (the
    stages after it never ran); the geometry future is still collected (within the deadline, if
    any), so no result leaves work behind that a later request would not wait for. A timeout
    result carries the timings of the stages that finished. Invalid arguments to ``request``
    (a non-finite capture time, a condition that is not a ``Condition``) raise, as in the other
    sources. One request at a time: ``request`` is not meant to be called concurrently.

    The worker thread is created once; ``close()`` (or leaving a ``with`` block) shuts it down.
    """

    def __init__(
        self,
        rewrite: Callable[[object, Condition], object],
        condition_stage: Callable[[object], object],
        backbone: Callable[[object, object], object],
        geometry: Callable[[object], object],
        head: Callable[[object, object], Proposal],
        *,
        timeout_s: float | None = None,
        clock: Clock = time.perf_counter,
        n_poses: int = DIFFWAM_POSE_COUNT,
    ) -> None:
        stages = {REWRITE: rewrite, CONDITIONING: condition_stage, BACKBONE: backbone,
                  GEOMETRY: geometry, HEAD: head, "clock": clock}
        for name, function in stages.items():
            if not callable(function):
                raise InvalidArgumentError(f"{name} must be callable, got {type(function).__name__}")
        if timeout_s is not None:
            timeout_s = float(timeout_s)
            if not (math.isfinite(timeout_s) and timeout_s > 0.0):
                raise InvalidArgumentError(f"timeout_s must be a positive number of seconds or None, got {timeout_s}")
        if isinstance(n_poses, bool) or not isinstance(n_poses, int) or n_poses < 2:
            raise InvalidArgumentError(f"n_poses must be an integer >= 2, got {n_poses!r}")
        self._rewrite, self._condition, self._backbone = rewrite, condition_stage, backbone
        self._geometry, self._head = geometry, head
        self.timeout_s = timeout_s
        self.n_poses = n_poses
        self._clock = clock
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="diffwam-geometry")
        self._closed = False

    def close(self, wait: bool = True) -> None:
        """Shut the worker down; queued geometry calls are cancelled. ``wait=True`` joins the
        worker, which blocks while a geometry call is still running (a hung one: forever)."""
        self._closed = True
        self._executor.shutdown(wait=wait, cancel_futures=True)

    def __enter__(self) -> ParallelProposalPipeline:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _timed_geometry(self, image: object) -> tuple[object, float]:
        result = _run_stage(GEOMETRY, self._geometry, image)
        return result, self._clock()

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        t_capture_s = float(t_capture_s)
        if not math.isfinite(t_capture_s):
            raise NonFiniteError(f"t_capture_s is {t_capture_s}")
        if not isinstance(condition, Condition):
            raise InvalidArgumentError(f"condition must be a Condition, got {type(condition).__name__}")
        if self._closed:
            raise PipelineClosedError("the pipeline is closed")

        t0 = self._clock()
        deadline_s = math.inf if self.timeout_s is None else self.timeout_s

        def since_launch_s() -> float:
            # Relative times keep the timeline's sums exact to rounding of small numbers, whatever
            # the clock's epoch.
            return self._clock() - t0

        def wait_s(now_s: float) -> float | None:
            # Future.result needs None, not inf, for "no deadline".
            return None if self.timeout_s is None else max(0.0, deadline_s - now_s)

        geometry_future = self._executor.submit(self._timed_geometry, image)
        timings: dict[str, float] = {}
        try:
            prompt = _run_stage(REWRITE, self._rewrite, image, condition)
            t_rewrite = since_launch_s()
            conditioning = _run_stage(CONDITIONING, self._condition, prompt)
            t_conditioning = since_launch_s()
            features = _run_stage(BACKBONE, self._backbone, image, conditioning)
            t_prediction = since_launch_s()
        except StageError as error:
            self._collect(geometry_future, wait_s(since_launch_s()))
            return ProposalResult(STATUS_FAILED, None, t_capture_s, since_launch_s(), error=str(error))
        timings[REWRITE] = t_rewrite
        timings[CONDITIONING] = t_conditioning - t_rewrite
        timings[BACKBONE] = t_prediction - t_conditioning

        try:
            geometry, t_geometry_abs = geometry_future.result(timeout=wait_s(t_prediction))
        except concurrent.futures.TimeoutError:
            elapsed = since_launch_s()
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, elapsed, timings,
                                  error=f"no proposal after {elapsed:.3f} s (timeout {self.timeout_s} s): geometry not ready")
        except StageError as error:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, since_launch_s(), error=str(error))
        timings[GEOMETRY] = t_geometry_abs - t0
        t_ready = max(t_prediction, timings[GEOMETRY])

        try:
            proposal = _run_stage(HEAD, self._head, features, geometry)
        except StageError as error:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, since_launch_s(), error=str(error))
        t_end = since_launch_s()
        timings[HEAD] = t_end - t_ready

        if not isinstance(proposal, Proposal):
            return ProposalResult(STATUS_FAILED, None, t_capture_s, t_end,
                                  error=f"head returned a {type(proposal).__name__}, not a Proposal")
        if len(proposal) != self.n_poses:
            return ProposalResult(STATUS_FAILED, None, t_capture_s, t_end,
                                  error=f"head returned {len(proposal)} poses, expected {self.n_poses}")
        if t_end > deadline_s:
            return ProposalResult(STATUS_TIMEOUT, None, t_capture_s, t_end, timings,
                                  error=f"proposal ready after {t_end:.3f} s > timeout {self.timeout_s} s")
        return ProposalResult(STATUS_OK, proposal, t_capture_s, t_end, timings)

    @staticmethod
    def _collect(future: concurrent.futures.Future, wait_s: float | None) -> None:
        """Wait up to ``wait_s`` (None: as long as it takes) for a branch whose result is no longer
        needed; its own error is dropped because the request already failed for an earlier reason."""
        try:
            future.result(timeout=wait_s)
        except (StageError, concurrent.futures.TimeoutError):
            pass


def pose_head_callable(model: PoseHead) -> Callable[[object, object], Proposal]:
    """A ``head`` stage running a ``diffwam_exec.posehead.PoseHead`` under ``torch.no_grad()``.

    ``features`` is what a ``posehead.FeatureProvider`` returns, the triple (features, anchor,
    noise_levels), and ``geometry`` a ``GeometryProvider``'s (H_g, W_g, 8) grid; tensors or arrays,
    cast to the model's dtype and device. Without a batch axis (features of rank 6) one is added;
    with one, the first batch element is returned. Shapes are checked by ``PoseHeadInputs``
    (``InvalidSizeError`` and friends, which the pipeline reports as a failed head).

    The 39 poses ``Cn_T_Ck`` (metres, capture camera frame RDF) and delta_k come from
    ``positions_m``, ``time_offsets_s`` and the raw 6D rotations, re-orthonormalised by the
    head's own Gram-Schmidt in float64: float32 rotations are orthonormal to only a few 1e-7,
    too close to ``Proposal``'s 1e-6 check. The model's train/eval mode is left as the caller
    set it. torch is imported here, so the pipeline itself does not need it.
    """
    import torch

    from diffwam_exec.posehead.inputs import PoseHeadInputs
    from diffwam_exec.posehead.rotations import rotation_6d_to_matrix

    reference = next(model.parameters())

    def tensor(value: object) -> torch.Tensor:
        return torch.as_tensor(value, dtype=reference.dtype, device=reference.device)

    def head(features: object, geometry: object) -> Proposal:
        if not (isinstance(features, (tuple, list)) and len(features) == 3):
            raise InvalidArgumentError("features must be the triple (features, anchor, noise_levels)")
        hidden, anchor, noise_levels = (tensor(x) for x in features)
        grid = tensor(geometry)
        if hidden.ndim == 6:
            hidden, anchor, noise_levels, grid = (x.unsqueeze(0) for x in (hidden, anchor, noise_levels, grid))
        with torch.no_grad():
            out = model(PoseHeadInputs(hidden, anchor, noise_levels, grid))
        rotations = rotation_6d_to_matrix(out.rotation_6d[0].to(torch.float64)).cpu().numpy()
        positions_m = out.positions_m[0].to(torch.float64).cpu().numpy()
        poses = np.repeat(np.eye(4)[np.newaxis], positions_m.shape[0], axis=0)
        poses[1:, :3, :3] = rotations
        poses[:, :3, 3] = positions_m
        return Proposal(poses, out.time_offsets_s.to(torch.float64).cpu().numpy())

    return head
