"""The recorded source: replays proposal results saved to an .npz file (``save_recording``)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from diffwam_exec.errors import EmptyError, InvalidArgumentError, InvalidSizeError
from diffwam_exec.sources.contract import SOURCE_STAGES, STATUS_OK, STATUSES, Condition, ProposalResult
from diffwam_exec.sources.proposal import DIFFWAM_POSE_COUNT, Proposal

_RECORDING_KEYS = ("poses", "delta_s", "latency_s", "status")


def save_recording(path: str | os.PathLike, results: Sequence[ProposalResult]) -> None:
    """Write ``results`` to an .npz file: ``poses`` (N, 39, 4, 4) and ``delta_s`` (N, 39) (NaN for
    results without a proposal), ``latency_s`` (N,), ``status`` (N,) strings, plus ``error`` (N,)
    strings and ``stage_timings_s`` (N, 5) in ``SOURCE_STAGES`` order (NaN where unknown)."""
    if len(results) == 0:
        raise EmptyError("a recording needs at least one result")
    n_poses = DIFFWAM_POSE_COUNT
    for result in results:
        if result.proposal is not None:
            n_poses = len(result.proposal)
            break
    poses = np.full((len(results), n_poses, 4, 4), np.nan)
    delta = np.full((len(results), n_poses), np.nan)
    timings = np.full((len(results), len(SOURCE_STAGES)), np.nan)
    for i, result in enumerate(results):
        if not isinstance(result, ProposalResult):
            raise InvalidArgumentError(f"results[{i}] is a {type(result).__name__}, not a ProposalResult")
        if result.proposal is not None:
            if len(result.proposal) != n_poses:
                raise InvalidSizeError(f"results[{i}] has {len(result.proposal)} poses, results before it {n_poses}")
            poses[i] = result.proposal.poses_cn_ck
            delta[i] = result.proposal.delta_s
        if result.stage_timings_s:
            timings[i] = [result.stage_timings_s.get(name, np.nan) for name in SOURCE_STAGES]
    np.savez(
        path,
        poses=poses,
        delta_s=delta,
        latency_s=np.array([r.latency_s for r in results]),
        status=np.array([r.status for r in results]),
        error=np.array([r.error for r in results]),
        stage_timings_s=timings,
    )


class RecordedSource:
    """Replays the results of an .npz recording (see ``save_recording``) in order, one per request,
    ignoring the image and condition and stamping each with the request's capture time. The file
    is read and validated when the source is made; a request past the last result raises
    ``EmptyError``."""

    def __init__(self, path: str | os.PathLike) -> None:
        with np.load(path, allow_pickle=False) as data:
            missing = [key for key in _RECORDING_KEYS if key not in data.files]
            if missing:
                raise InvalidArgumentError(f"{path}: recording lacks arrays {missing}")
            poses, delta = data["poses"], data["delta_s"]
            latency, status = data["latency_s"], data["status"]
            error = data["error"] if "error" in data.files else None
            timings = data["stage_timings_s"] if "stage_timings_s" in data.files else None
        n = latency.shape[0]
        if n == 0:
            raise EmptyError(f"{path}: the recording is empty")
        if poses.ndim != 4 or poses.shape[0] != n or poses.shape[2:] != (4, 4):
            raise InvalidSizeError(f"{path}: poses must be ({n}, N, 4, 4), got {poses.shape}")
        expected = {"delta_s": (n, poses.shape[1]), "latency_s": (n,), "status": (n,), "error": (n,),
                    "stage_timings_s": (n, len(SOURCE_STAGES))}
        for name, array in (("delta_s", delta), ("status", status), ("error", error), ("stage_timings_s", timings)):
            if array is not None and array.shape != expected[name]:
                raise InvalidSizeError(f"{path}: {name} must be {expected[name]}, got {array.shape}")
        self._entries: list[tuple[str, Proposal | None, float, dict[str, float], str]] = []
        for i in range(n):
            state = str(status[i])
            if state not in STATUSES:
                raise InvalidArgumentError(f"{path}: status[{i}] is {state!r}, not one of {STATUSES}")
            proposal = Proposal(poses[i], delta[i]) if state == STATUS_OK else None
            stage = {} if timings is None or np.isnan(timings[i]).any() else dict(zip(SOURCE_STAGES, map(float, timings[i])))
            message = str(error[i]) if error is not None else ""
            if state != STATUS_OK and not message:
                message = f"recorded {state}"
            # Validate every entry now, so a bad file fails before flight rather than mid-mission.
            ProposalResult(state, proposal, 0.0, float(latency[i]), stage, message)
            self._entries.append((state, proposal, float(latency[i]), stage, message))
        self._next = 0

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def remaining(self) -> int:
        return len(self._entries) - self._next

    def request(self, image: object, t_capture_s: float, condition: Condition) -> ProposalResult:
        if self._next >= len(self._entries):
            raise EmptyError(f"recording exhausted: all {len(self._entries)} proposals were replayed")
        state, proposal, latency, stage, message = self._entries[self._next]
        result = ProposalResult(state, proposal, t_capture_s, latency, stage, message)
        self._next += 1
        return result
