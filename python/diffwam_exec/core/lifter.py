"""Capture-time lifting in the core (eq:world_transform, eq:body_transform): the per-call form
and ``ProposalLifter``, the executor's hot path with the extrinsic validated once."""

from __future__ import annotations

import ctypes
from ctypes import c_void_p

import numpy as np

from diffwam_exec.core._abi import (
    dwm_lift_proposal,
    dwm_lifter_create,
    dwm_lifter_destroy,
    dwm_lifter_lift,
)
from diffwam_exec.core._arrays import (
    POINTER_OFFSET, POSE, address, as_f64, as_pose_batch, float64_array, object_address, pointer_at, raise_for)


def lift_proposal_arrays(T_w_b_capture, T_b_c, T_cn_ck) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Capture-time lifting (eq:world_transform, eq:body_transform) on raw arrays.

    ``T_w_b_capture`` (4, 4): body pose at the capture time t_n; ``T_b_c`` (4, 4): camera-to-body
    extrinsic; ``T_cn_ck`` (n, 4, 4): the proposal, first pose the identity.
    Returns ``(T_w_ck, T_w_bk, yaw_ned_rad)`` of shapes (n, 4, 4), (n, 4, 4), (n,).
    """
    # The hot path of the executor: conversions and checks inlined (see docs/BENCHMARKS.md).
    wb = float64_array(T_w_b_capture, "T_w_b_capture")
    bc = float64_array(T_b_c, "T_b_c")
    proposal = float64_array(T_cn_ck, "T_cn_ck")
    shape = proposal.shape
    if wb.shape != POSE or bc.shape != POSE or len(shape) != 3 or shape[1:] != POSE or not shape[0]:
        as_f64(wb, POSE, "T_w_b_capture")
        as_f64(bc, POSE, "T_b_c")
        as_pose_batch(proposal, "T_cn_ck")
    n = shape[0]
    T_w_ck = np.empty((n, 4, 4))
    T_w_bk = np.empty((n, 4, 4))
    yaw = np.empty(n)
    if POINTER_OFFSET is not None:  # address inlined: the seven arguments are most of the cost
        status = dwm_lift_proposal(
            pointer_at(object_address(wb) + POINTER_OFFSET), pointer_at(object_address(bc) + POINTER_OFFSET),
            pointer_at(object_address(proposal) + POINTER_OFFSET), n,
            pointer_at(object_address(T_w_ck) + POINTER_OFFSET), pointer_at(object_address(T_w_bk) + POINTER_OFFSET),
            pointer_at(object_address(yaw) + POINTER_OFFSET),
        )
    else:
        status = dwm_lift_proposal(
            address(wb), address(bc), address(proposal), n, address(T_w_ck), address(T_w_bk), address(yaw)
        )
    if status:
        raise_for(status)
    return T_w_ck, T_w_bk, yaw


class ProposalLifter:
    """Capture-time lifting for one camera mounting: ``T_b_c`` (4, 4) is validated and inverted
    once, as befits a calibration that is fixed for a flight."""

    __slots__ = ("_handle", "__weakref__")

    def __init__(self, T_b_c) -> None:
        extrinsic = as_f64(T_b_c, POSE, "T_b_c")
        self._handle = c_void_p()
        status = dwm_lifter_create(address(extrinsic), ctypes.byref(self._handle))
        if status:
            raise_for(status)

    def close(self) -> None:
        """Free the core's object now rather than when garbage-collected; a later lift raises
        ``NullPointerError``."""
        handle = getattr(self, "_handle", None)
        if handle:
            self._handle = c_void_p()
            dwm_lifter_destroy(handle)

    __del__ = close

    def __enter__(self) -> ProposalLifter:
        return self

    def __exit__(self, *_exception) -> None:
        self.close()

    def lift_block(self, T_w_b_capture, T_cn_ck) -> np.ndarray:
        """The lifted proposal as one (33 n,) block: n poses W_T_Ck (n*16 values), then n poses
        W_T_Bk, then n yaws; ``lift`` splits it. The executor's hot path."""
        wb = float64_array(T_w_b_capture, "T_w_b_capture")
        proposal = float64_array(T_cn_ck, "T_cn_ck")
        shape = proposal.shape
        if wb.shape != POSE or len(shape) != 3 or shape[1:] != POSE or not shape[0]:
            as_f64(wb, POSE, "T_w_b_capture")
            as_pose_batch(proposal, "T_cn_ck")
        n = shape[0]
        block = np.empty(33 * n)
        if POINTER_OFFSET is not None:  # address inlined: the pointers are much of this call's cost
            status = dwm_lifter_lift(self._handle, pointer_at(object_address(wb) + POINTER_OFFSET),
                                  pointer_at(object_address(proposal) + POINTER_OFFSET), n,
                                  pointer_at(object_address(block) + POINTER_OFFSET))
        else:
            status = dwm_lifter_lift(self._handle, address(wb), address(proposal), n, address(block))
        if status:
            raise_for(status)
        return block

    def lift(self, T_w_b_capture, T_cn_ck) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T_w_ck, T_w_bk, yaw_ned_rad)`` as ``lift_proposal_arrays`` returns them: views of one
        block made fresh by this call (one allocation on the hot path), so they share memory with
        each other and with nothing else: writing one never changes another call's result, but a
        caller that writes into one and keeps the others should copy first."""
        block = self.lift_block(T_w_b_capture, T_cn_ck)
        n = block.shape[0] // 33
        return block[: 16 * n].reshape(n, 4, 4), block[16 * n : 32 * n].reshape(n, 4, 4), block[32 * n :]
