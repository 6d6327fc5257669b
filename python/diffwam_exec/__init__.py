"""diffwam-exec: real-time executor and pose head of DiffWAM / FastDreamer.

Frames (docs/DESIGN.md): camera C is RDF (x right, y down, z forward), body B is FRD, world W is the
autopilot's local NED frame. A pose ``T_a_b`` is a 4x4 float64 transform mapping frame-b
coordinates into frame a. Times are float64 seconds on the executor's monotonic clock.

``diffwam_exec.estimation.state_estimation`` (filterpy, slow to import) is imported on its own.
"""

from diffwam_exec.errors import (
    CoreError,
    CoreLibraryNotFoundError,
    DiscontinuityError,
    EmptyError,
    InternalError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
    NotRotationError,
    NullPointerError,
    OutOfRangeError,
)
from diffwam_exec.core.geometry import CameraExtrinsic, Pose
from diffwam_exec.planning.lifting import LiftedProposal, lift_proposal, lift_proposal_at_capture
from diffwam_exec.core import PoseHistory, ProposalLifter, Reference
from diffwam_exec.sources.proposal import Proposal, default_time_offsets
from diffwam_exec.planning.trajectory import (
    ContinuityTolerance,
    PredictedState,
    ReferenceSample,
    TrackingModel,
    concatenate,
    phi,
    reference_from_lifted_proposal,
    sample_reference,
)

__version__ = "0.1.0"

__all__ = [
    "CameraExtrinsic",
    "ContinuityTolerance",
    "CoreError",
    "CoreLibraryNotFoundError",
    "DiscontinuityError",
    "EmptyError",
    "InternalError",
    "InvalidArgumentError",
    "InvalidSizeError",
    "LiftedProposal",
    "NonFiniteError",
    "NotIncreasingError",
    "NotRotationError",
    "NullPointerError",
    "OutOfRangeError",
    "Pose",
    "PoseHistory",
    "PredictedState",
    "Proposal",
    "ProposalLifter",
    "Reference",
    "ReferenceSample",
    "TrackingModel",
    "concatenate",
    "default_time_offsets",
    "lift_proposal",
    "lift_proposal_at_capture",
    "phi",
    "reference_from_lifted_proposal",
    "sample_reference",
]
