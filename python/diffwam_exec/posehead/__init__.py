"""The DiffWAM / DiffWAM-Flash pose head (pure torch + numpy; it does not use the C++ core).

Modules, one responsibility each:
  config       sizes (paper defaults, ``reduced()`` for CPU), loss and teacher constants
  inputs       the tensors the head consumes/returns and the feature-provider interfaces
  model        the head (front end, state fusion, factorized blocks, decoder, metric heads)
  grid_motion  temporal and anchor association, gated residual, memory pooling
  geometry     the 8-channel geometry grid, scene scale s0, geometry encoder
  rotations    6D (columns) <-> matrix by Gram-Schmidt, squared geodesic (torch)
  losses       L_pos + lambda_R L_rot
  teacher      pi^3 + MoGe2 teacher trajectories (alpha, alignment, resampling)
  adapters     MoGe-2, depth/LiDAR and pi^3 outputs -> grid / poses / depth
  metrics      FDE, RMSE, ADE, RoE, endpoint success, per task family
  synthetic    a task whose trajectories are recoverable from generated features
  layers, validation: helpers (float64 rotations: ``diffwam_exec.so3_numpy``)
"""

from diffwam_exec.posehead.config import LossConfig, PoseHeadConfig, TeacherConfig
from diffwam_exec.posehead.inputs import FeatureProvider, GeometryProvider, PoseHeadInputs, PoseHeadOutput
from diffwam_exec.posehead.losses import PoseLoss, pose_loss
from diffwam_exec.posehead.model import PoseHead, parameter_count_by_component
from diffwam_exec.posehead.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix, squared_geodesic
from diffwam_exec.posehead.teacher import TeacherCalibrationError, TeacherTrajectory, teacher_trajectory

__all__ = [
    "FeatureProvider",
    "GeometryProvider",
    "LossConfig",
    "PoseHead",
    "PoseHeadConfig",
    "PoseHeadInputs",
    "PoseHeadOutput",
    "PoseLoss",
    "TeacherCalibrationError",
    "TeacherConfig",
    "TeacherTrajectory",
    "matrix_to_rotation_6d",
    "parameter_count_by_component",
    "pose_loss",
    "rotation_6d_to_matrix",
    "squared_geodesic",
    "teacher_trajectory",
]
