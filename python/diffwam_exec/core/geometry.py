"""Small value types: a rigid pose and the camera-to-body extrinsic.

A ``Pose`` holds ``T_a_b``: the 4x4 transform mapping frame-b coordinates into frame a
(x_a = R x_b + p). It is validated on construction (finite, orthonormal rotation with det +1
within ``core.ROTATION_TOLERANCE``) and immutable.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from diffwam_exec import core
from diffwam_exec.errors import InvalidSizeError, OutOfRangeError


def _frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array, dtype=np.float64, copy=True, order="C")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform ``T_a_b`` as a read-only (4, 4) float64 matrix."""

    matrix: np.ndarray

    def __post_init__(self) -> None:
        matrix = _frozen(self.matrix)
        if matrix.shape != (4, 4):
            raise InvalidSizeError(f"Pose: expected a (4, 4) matrix, got shape {matrix.shape}")
        core.se3_check(matrix)
        object.__setattr__(self, "matrix", matrix)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(4))

    @classmethod
    def from_rotation_translation(cls, R, p) -> Pose:
        R = np.asarray(R, dtype=np.float64)
        p = np.asarray(p, dtype=np.float64)
        if R.shape != (3, 3) or p.shape != (3,):
            raise InvalidSizeError(f"Pose: R must be (3, 3) and p (3,), got {R.shape} and {p.shape}")
        matrix = np.eye(4)
        matrix[:3, :3] = R
        matrix[:3, 3] = p
        return cls(matrix)

    @classmethod
    def from_quaternion(cls, q_wxyz, p=(0.0, 0.0, 0.0)) -> Pose:
        """From a Hamilton quaternion (w, x, y, z), normalised first, and a translation."""
        return cls.from_rotation_translation(core.so3_from_quaternion(q_wxyz), p)

    @property
    def R(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def p(self) -> np.ndarray:
        return self.matrix[:3, 3]

    @property
    def quaternion_wxyz(self) -> np.ndarray:
        return core.so3_to_quaternion(self.R)

    @property
    def yaw_ned(self) -> float:
        """Yaw (rad) of this pose read as a body FRD frame in world NED."""
        return core.se3_yaw_ned(self.matrix)

    def inverse(self) -> Pose:
        return Pose(core.se3_inverse(self.matrix))

    def __matmul__(self, other: Pose) -> Pose:
        """``T_a_b @ T_b_c = T_a_c``."""
        if not isinstance(other, Pose):
            return NotImplemented
        return Pose(core.se3_compose(self.matrix, other.matrix))

    def interpolate(self, other: Pose, alpha: float) -> Pose:
        """Slerp in rotation, linear in translation, ``alpha`` in [0, 1]."""
        return Pose(core.se3_interpolate(self.matrix, other.matrix, alpha))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Pose) and bool(np.array_equal(self.matrix, other.matrix))

    def __hash__(self) -> int:
        return hash(self.matrix.tobytes())

    def __repr__(self) -> str:
        return f"Pose(p={np.array2string(self.p, precision=4)}, q_wxyz={np.array2string(self.quaternion_wxyz, precision=4)})"


# Camera RDF -> body FRD for a camera looking along the body's x axis (the default mounting):
# camera x (right) = body y, camera y (down) = body z, camera z (forward) = body x.
R_B_C_FORWARD = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
R_B_C_FORWARD.setflags(write=False)


def _rot_y(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class CameraExtrinsic:
    """The calibrated camera-to-body transform ``B_T_C`` (maps camera RDF coordinates into body
    FRD coordinates). Default: a forward-looking camera at the body origin."""

    T_b_c: Pose = field(default_factory=lambda: Pose.from_rotation_translation(R_B_C_FORWARD, np.zeros(3)))

    @classmethod
    def forward(cls, pitch_down_rad: float = 0.0, lever_arm_b_m=(0.0, 0.0, 0.0)) -> CameraExtrinsic:
        """A camera looking forward, tilted down by ``pitch_down_rad`` (rad, nose-down positive),
        its optical centre at ``lever_arm_b_m`` (metres, body FRD)."""
        R_b_c = _rot_y(-pitch_down_rad) @ R_B_C_FORWARD
        return cls(Pose.from_rotation_translation(R_b_c, lever_arm_b_m))

    @classmethod
    def from_matrix(cls, T_b_c) -> CameraExtrinsic:
        return cls(Pose(T_b_c))

    def at(self, T_w_b, t_s: float | None = None) -> CameraExtrinsic:
        """B_T_C when the body is at ``T_w_b`` at time ``t_s``: fixed to the body, so always itself."""
        return self

    @cached_property
    def lifter(self) -> core.ProposalLifter:
        """The core's lifter for this mounting, made on first use."""
        return core.ProposalLifter(self.T_b_c.matrix)


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class StabilisedCamera:
    """A camera that a gimbal holds level, ``pitch_down_rad`` below the horizon, with the body's
    heading, its optical centre at ``lever_arm_b_m`` (body FRD): B_T_C changes with the body's
    roll and pitch. ``at(T_w_b)`` is the extrinsic at one body pose:
    W_R_C = R_z(yaw_b) . R_B_C(pitch) of a level forward camera, B_R_C = W_R_B^T . W_R_C."""

    pitch_down_rad: float = 0.0
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def at(self, T_w_b, t_s: float | None = None) -> CameraExtrinsic:
        body = _as_pose(T_w_b)
        R_w_c = _rot_z(body.yaw_ned) @ _rot_y(-self.pitch_down_rad) @ R_B_C_FORWARD
        return CameraExtrinsic(Pose.from_rotation_translation(body.R.T @ R_w_c, self.lever_arm_b_m))


def _as_pose(T) -> Pose:
    return T if isinstance(T, Pose) else Pose(np.asarray(T, dtype=np.float64))


# GIMBAL_DEVICE_FLAGS (MAVLink gimbal protocol v2)
GIMBAL_YAW_LOCK = 16
GIMBAL_YAW_IN_VEHICLE_FRAME = 32
GIMBAL_YAW_IN_EARTH_FRAME = 64


def gimbal_yaw_in_earth_frame(flags: int) -> bool:
    """Whether a GIMBAL_DEVICE_ATTITUDE_STATUS quaternion's yaw is relative to north (else to the
    vehicle's heading): the IN_EARTH / IN_VEHICLE flags, or for a device that sets neither
    (protocol before their introduction) YAW_LOCK."""
    if flags & GIMBAL_YAW_IN_EARTH_FRAME:
        return True
    if flags & GIMBAL_YAW_IN_VEHICLE_FRAME:
        return False
    return bool(flags & GIMBAL_YAW_LOCK)


class GimbalCamera:
    """A camera on a gimbal that reports its attitude (MAVLink GIMBAL_DEVICE_ATTITUDE_STATUS), its
    optical centre at ``lever_arm_b_m`` (body FRD). ``add`` takes each report (executor time,
    quaternion, flags); ``at(T_w_b, t_s)`` is B_T_C from the report nearest ``t_s``, within
    ``max_age_s`` (else ``OutOfRangeError``: no request from a capture whose camera attitude is
    unknown). The gimbal's quaternion rotates its FRD axes into the earth frame (NED) or, with
    the yaw in the vehicle frame, into NED turned by the vehicle's yaw; roll and pitch are
    relative to the horizon either way (gimbal protocol v2). The camera looks along the
    gimbal's x axis: W_R_C = R_f . R(q) . R_B_C_FORWARD, B_R_C = W_R_B^T . W_R_C. Thread-safe:
    the receive thread adds while the executor's core reads."""

    def __init__(self, lever_arm_b_m=(0.0, 0.0, 0.0), max_age_s: float = 0.2, capacity: int = 256) -> None:
        self.lever_arm_b_m = tuple(float(x) for x in lever_arm_b_m)
        self.max_age_s = float(max_age_s)
        self._reports: deque[tuple[float, np.ndarray, bool]] = deque(maxlen=capacity)
        self._lock = threading.Lock()

    def add(self, t_s: float, q_wxyz, flags: int) -> None:
        """One attitude report at executor time ``t_s``; a non-finite or zero quaternion is refused."""
        rotation = Pose.from_quaternion(np.asarray(q_wxyz, dtype=np.float64)).R  # checks it
        with self._lock:
            self._reports.append((float(t_s), rotation, gimbal_yaw_in_earth_frame(int(flags))))

    def at(self, T_w_b, t_s: float | None = None) -> CameraExtrinsic:
        with self._lock:
            reports = list(self._reports)
        if t_s is None or not reports:
            raise OutOfRangeError("no gimbal attitude (GIMBAL_DEVICE_ATTITUDE_STATUS) received yet")
        t_report, R_f_g, in_earth = min(reports, key=lambda report: abs(report[0] - t_s))
        if abs(t_report - t_s) > self.max_age_s:
            raise OutOfRangeError(f"no gimbal attitude within {self.max_age_s} s of {t_s:.3f} s "
                                  f"(nearest at {t_report:.3f} s)")
        body = _as_pose(T_w_b)
        R_w_f = np.eye(3) if in_earth else _rot_z(body.yaw_ned)
        R_w_c = R_w_f @ R_f_g @ R_B_C_FORWARD
        return CameraExtrinsic(Pose.from_rotation_translation(body.R.T @ R_w_c, self.lever_arm_b_m))
