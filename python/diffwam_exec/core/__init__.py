"""The core: the C ABI of ``include/diffwam/c_api.h`` (``_abi``, mirrored one to one) and its
wrappers by domain, the only modules that call it.

Every wrapper converts its array arguments to contiguous float64 (a no-op for arrays that already
are), checks their shapes, passes raw data pointers (``numpy.ctypeslib.ndpointer`` costs several
times more per array: docs/BENCHMARKS.md, "ctypes boundary and lifting") and turns a non-zero
status into the typed exception of ``errors.py`` carrying the core's message. Outputs are fresh
arrays owned by the caller, with two exceptions for the hot paths, each documented where it
applies: ``ProposalLifter.lift`` returns three views of one fresh block (the caller owns the
block; the views share it), and ``SetpointFrameEncoder.sample`` is the encoder's own buffer,
overwritten by its next call.

Poses are (4, 4) arrays ``T_a_b`` (row-major, x_a = R x_b + p); batches are (n, 4, 4).
"""

from diffwam_exec.checks import ROTATION_TOLERANCE
from diffwam_exec.core._abi import (
    COEFFICIENTS,
    EXPECTED_ABI_VERSION,
    MAVLINK_SETPOINT_FRAME_MAX,
    MAX_TRANSLATION_M,
    REFERENCE_AXES,
    SAMPLE_SIZE,
    TRANSITION_COEFFICIENTS,
)
from diffwam_exec.core._abi import _lib  # noqa: F401  (the loaded library, for tools that need its path)
from diffwam_exec.core.library import abi_version, noop, noop3, status_name, version
from diffwam_exec.core.lifter import ProposalLifter, lift_proposal_arrays
from diffwam_exec.core.pose_history import PoseHistory
from diffwam_exec.core.propagation import propagate_state, tracking_model_second_order
from diffwam_exec.core.reference import SAMPLE, Reference, SampleLayout
from diffwam_exec.core.se3 import (
    se3_check,
    se3_compose,
    se3_interpolate,
    se3_inverse,
    se3_yaw_ned,
    so3_from_quaternion,
    so3_to_quaternion,
)
from diffwam_exec.core.setpoint_frame import SetpointFrameEncoder
from diffwam_exec.core.transition import (
    QP_STATUS_NAMES,
    TRANSITION_DEFAULTS,
    QpResult,
    TransitionDefaults,
    TransitionQp,
    TransitionResult,
    plan_transition,
    qp_solve,
    transition_qp,
    transition_settings,
)

__all__ = [
    "COEFFICIENTS", "EXPECTED_ABI_VERSION", "MAVLINK_SETPOINT_FRAME_MAX", "MAX_TRANSLATION_M", "QP_STATUS_NAMES",
    "REFERENCE_AXES", "ROTATION_TOLERANCE", "SAMPLE", "SAMPLE_SIZE", "SampleLayout", "TRANSITION_COEFFICIENTS", "TRANSITION_DEFAULTS",
    "PoseHistory", "ProposalLifter", "QpResult", "Reference", "SetpointFrameEncoder", "TransitionDefaults",
    "TransitionQp", "TransitionResult", "abi_version",
    "lift_proposal_arrays", "noop", "noop3", "plan_transition", "propagate_state", "qp_solve", "se3_check",
    "se3_compose", "se3_interpolate", "se3_inverse", "se3_yaw_ned", "so3_from_quaternion", "so3_to_quaternion",
    "status_name", "tracking_model_second_order", "transition_qp", "transition_settings", "version",
]
