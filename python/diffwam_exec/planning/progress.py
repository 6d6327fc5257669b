"""Progress-aware connection: which prefix of a new proposal the vehicle has already covered
(paper sec:handoff, "Progress-aware transition requirements"; DESIGN.md, Handoff).

Between the capture time t_n and the handoff t_h the vehicle flew the committed reference tau^-,
not the new proposal, so elapsed time Delta_n says nothing about how much of the proposal is done.
A proposal prefix may be skipped only where the motion flown on [t_n, t_h] covered it, checked by
a *monotone* alignment of progress, never by nearest-point proximity: an orbit returns near its
start and a figure eight crosses itself, so proximity would skip motion nobody flew.

Progress (metres) is a monotone coordinate along a sampled path. A segment between neighbouring
samples is *moving* when its mean speed is at least ``stationary_speed_m_s`` and then adds its
length; otherwise it is *hovering* and adds ``hover_progress_speed_m_s`` x its duration instead
(the drift of a hover is not task progress, but hovering for a while is, so a proposal that starts
with a 1 s hover is covered by 1 s of hover and not instantly). There is no separate turning term:
turning in place is hovering, so it advances progress with time and is checked by comparing yaw.

Common start: proposal sample 0 is the capture pose, the vehicle's *estimate* at t_n, while the
executed motion starts at the committed *reference* at t_n. Their difference is the tracking error
at capture, known exactly and no error of the model's, so the proposal is translated by it
before the comparison: what is compared is the motion from a common start (without it, that
tracking error alone can use up the position tolerance at sample 0: docs/DESIGN.md section 6).
The connection itself still joins the proposal where it lies (the handoff's transition absorbs
the offset).

Alignment: proposal sample k (progress P_k) is compared with the executed path at the same
progress P_k (linear interpolation over progress). Sample k matches when
  * the positions differ by at most ``position_tolerance_m``;
  * k = 0: the yaws differ by at most ``heading_tolerance_rad``;
  * k >= 1: the proposal segment k-1 -> k and the executed segment that arrives at progress P_k
    are both moving, and their directions of motion (3-D unit vectors, NED) differ by at most
    ``heading_tolerance_rad``; or both hover and the yaws at P_k differ by at most that much.
    One moving while the other hovers is a mismatch: hovering does not fly a segment, and flying
    does not satisfy a hover.
The covered index is the largest k such that every j <= k matches and P_k <= executed progress +
``progress_tolerance_m``. Since progress is monotone on both paths the alignment can never jump
forward to a later pass through the same place.

Projection (where the vehicle is along a proposal that disagrees with the executed path). A learned
model sees one image, not the vehicle's velocity, and consecutive answers disagree by a few tenths
of a metre, so its first samples often leave the capture pose in a direction 20-50 degrees off
the executed motion and the sample-by-sample match above fails at sample 1 although the vehicle
is plainly flying the same task. The vehicle's position at t_h is therefore also projected onto
the proposal's polyline, searched only up to ``projection_window`` x the executed progress (plus
the progress tolerance): the vehicle cannot be further along the task than it has flown, which
keeps the guarantee that proximity never skips motion nobody flew (an orbit's end or a figure
eight's second crossing lie far beyond that progress). The projection counts when
  * the executed motion at t_h is moving (hovering is matched by time and yaw above);
  * the projected point's distance is within ``position_tolerance_m`` +
    ``position_tolerance_per_m`` x its progress (a model's error grows along its horizon);
  * the proposal's direction of motion there is within ``projection_heading_tolerance_rad`` (90
    degrees) of the executed direction at t_h: the vehicle moves forward along the proposal, not
    across it. Consecutive model answers and the transitions between them differ in direction
    by far more than a tight bound would allow (docs/DESIGN.md section 6), so the distance bound
    is what tells a bend of the model's from a different path.
The covered index is then the largest of the prefix match's and the last sample at or before the
projected point (reason ``"projected"`` when the projection decided). The paper's rule (sec:handoff,
"progress-aware") is that skipping follows the progress actually made, not elapsed time and not
mere proximity; the projection measures progress by where the vehicle is *along the task the
proposal describes*, bounded by the distance really flown, which is that rule for a proposal that
is offset, rotated or scaled against the flown path.

Reason codes (``ProgressAlignment.reason``):
  * ``"skip_not_allowed"``: the task context forbids skipping; covered_index = 0.
  * ``"diverged_at_k"``: sample ``diverged_index`` (0 = the capture pose itself) did not match;
    covered_index = max(diverged_index - 1, 0).
  * ``"no_motion"``: the executed progress does not reach proposal sample 1; covered_index = 0.
  * ``"covered"``: every sample reached by the executed progress matched; covered_index >= 1 is
    the last of them and later samples remain.
  * ``"projected"``: the prefix match covered less than the projection of the vehicle's position
    (above), which set covered_index; ``diverged_index`` keeps where the prefix match stopped.
  * ``"fully_covered"``: the whole proposal was covered (covered_index = n - 1); nothing of it
    remains to connect to, so the planner should refresh rather than connect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from diffwam_exec.checks import require_strictly_increasing
from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError

START_TIME_TOLERANCE_S = 1e-6
"""How far the executed motion's first time and the proposal's capture time may differ (s): both
must be t_n, otherwise the executed motion does not start where the proposal does."""

_MODE_PROBE = 1e-9
"""Relative step (of max(1 m, P_k)) back from P_k to pick the executed segment *arriving* at P_k,
so that a sample boundary that coincides with P_k up to rounding selects the right segment."""


@dataclass(frozen=True)
class ProgressConfig:
    """Tolerances of the progress alignment; SI units.

    ``position_tolerance_m`` (0.5 m): largest distance between the executed and the proposed
    position at equal progress, both from a common start (the tracking error at capture is
    removed first, module doc): the error of a learned proposal; half the 1 m indoor
    endpoint-success radius keeps a covered prefix well inside what counts as reaching a target.
    ``heading_tolerance_rad`` (0.35 rad, 20 deg): largest difference in direction of motion
    (moving) or yaw (hovering, and at the capture pose). Loose enough for the direction jitter of
    predicted samples 0.13 s apart, tight enough that a turn not taken is caught within a sample
    or two.
    ``stationary_speed_m_s`` (0.2 m/s): a segment slower than this hovers. Above position-hold
    drift and the sample-to-sample jitter of predicted hover poses (2.5 cm per 0.13 s sample),
    below any speed at which a proposal deliberately flies.
    ``hover_progress_speed_m_s`` (1.0 m/s): metres of progress per second of hover; must be > 0 so
    that progress is strictly increasing. Its value fixes what a metre of progress tolerance
    means while hovering (1 s of hover = 1 m).
    ``progress_tolerance_m`` (0.02 m): how far a proposal sample's progress may exceed the
    executed progress and still count as reached: rounding and the chord-versus-arc difference of
    two differently sampled polylines, not a distance the vehicle may be short by (at 1 m/s of
    hover progress that is 20 ms of hover).
    ``position_tolerance_per_m`` (0.2): growth of the projection's distance tolerance per metre
    of proposal progress. Twice the model-like errors (a 0.2 rad disagreement about a target, a
    1 m bend at the horizon end, on top of DiffWAM's trajectory RMSE of about 0.35 m over 5 s)
    put the proposal up to 0.5 + 0.2 x its progress from the flown path; a lane change of 4.5 m
    not taken is further (1.38 m at 4.3 m, in the tests).
    ``projection_window`` (1.5): the projection searches the proposal up to this multiple of the
    executed progress: room for a proposal scaled against the flown path (DiffWAM's metric-scale
    error is a few per cent) and for the detours of its noise (twice the model-like noise makes a
    proposal's path up to 40 % longer than the task's over the first metre), far short of an
    orbit's or a figure eight's return.
    ``projection_heading_tolerance_rad`` (pi/2): largest angle between the proposal's direction of
    motion at the projected point and the executed direction at t_h (module doc).
    """

    position_tolerance_m: float = 0.5
    heading_tolerance_rad: float = 0.35
    stationary_speed_m_s: float = 0.2
    hover_progress_speed_m_s: float = 1.0
    progress_tolerance_m: float = 0.02
    position_tolerance_per_m: float = 0.2
    projection_window: float = 1.5
    projection_heading_tolerance_rad: float = np.pi / 2.0

    def __post_init__(self) -> None:
        positive = {
            "position_tolerance_m": self.position_tolerance_m,
            "heading_tolerance_rad": self.heading_tolerance_rad,
            "stationary_speed_m_s": self.stationary_speed_m_s,
            "hover_progress_speed_m_s": self.hover_progress_speed_m_s,
            "projection_heading_tolerance_rad": self.projection_heading_tolerance_rad,
        }
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0.0):
                raise InvalidArgumentError(
                    f"ProgressConfig.{name} must be a positive finite number, got {value}"
                )
        for name in ("heading_tolerance_rad", "projection_heading_tolerance_rad"):
            if not getattr(self, name) <= np.pi:
                raise InvalidArgumentError(f"ProgressConfig.{name} must be at most pi, got {getattr(self, name)}")
        if not (np.isfinite(self.position_tolerance_per_m) and self.position_tolerance_per_m >= 0.0):
            raise InvalidArgumentError(
                "ProgressConfig.position_tolerance_per_m must be a non-negative finite number, "
                f"got {self.position_tolerance_per_m}"
            )
        if not (np.isfinite(self.projection_window) and 1.0 <= self.projection_window <= 2.0):
            raise InvalidArgumentError(
                f"ProgressConfig.projection_window must be in [1, 2], got {self.projection_window}"
            )
        if not (np.isfinite(self.progress_tolerance_m) and self.progress_tolerance_m >= 0.0):
            raise InvalidArgumentError(
                "ProgressConfig.progress_tolerance_m must be a non-negative finite number, "
                f"got {self.progress_tolerance_m}"
            )


@dataclass(frozen=True, eq=False)
class ProgressAlignment:
    """Result of :func:`covered_prefix`.

    ``covered_index``: largest proposal index k whose prefix 0..k is covered (0 = nothing skipped;
    index 0 is the capture pose). ``executed_progress`` (m): progress of the executed motion.
    ``projected_progress`` (m): the proposal progress of the vehicle's projected position at t_h
    when the projection counted (module doc), else None; ``projection_distance_m`` its distance.
    ``proposal_progress`` (n,) read-only (m): progress of each proposal sample, 0 at index 0.
    ``reason``: one of the codes in the module docstring. ``diverged_index``: the first sample that
    did not match when reason is ``"diverged_at_k"``, else None. ``detail``: human-readable cause.
    ``capture_offset_m``: distance from the committed reference at t_n to the capture pose (the
    tracking error at capture), removed from the proposal before the comparison (module doc).
    """

    covered_index: int
    executed_progress: float
    proposal_progress: np.ndarray
    reason: str
    diverged_index: int | None = None
    detail: str = ""
    projected_progress: float | None = None
    projection_distance_m: float | None = None
    capture_offset_m: float = 0.0


def _check_path(name: str, t_s, p_ned, yaw_rad) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.array(t_s, dtype=np.float64, copy=True)
    p = np.array(p_ned, dtype=np.float64, copy=True)
    yaw = np.array(yaw_rad, dtype=np.float64, copy=True)
    if t.ndim != 1 or t.shape[0] < 2:
        raise InvalidSizeError(f"{name}_t_s: expected shape (m,) with m >= 2, got {t.shape}")
    m = t.shape[0]
    if p.shape != (m, 3):
        raise InvalidSizeError(f"{name}_p_ned: expected shape ({m}, 3), got {p.shape}")
    if yaw.shape != (m,):
        raise InvalidSizeError(f"{name}_yaw_rad: expected shape ({m},), got {yaw.shape}")
    for label, array in ((f"{name}_t_s", t), (f"{name}_p_ned", p), (f"{name}_yaw_rad", yaw)):
        bad = np.flatnonzero(~np.isfinite(array.reshape(m, -1)).all(axis=1))
        if bad.size:
            raise NonFiniteError(f"{label}: NaN or Inf at sample {int(bad[0])}")
    require_strictly_increasing(t, f"{name}_t_s", "t")
    return t, p, np.unwrap(yaw)


def _progress(
    t: np.ndarray, p: np.ndarray, config: ProgressConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Progress (m,) in metres, moving flag (m-1,) and unit direction (m-1, 3) of each segment
    (zero for hovering segments)."""
    dt = np.diff(t)
    step = np.diff(p, axis=0)
    length = np.linalg.norm(step, axis=1)
    moving = length >= config.stationary_speed_m_s * dt
    increment = np.where(moving, length, config.hover_progress_speed_m_s * dt)
    direction = np.zeros_like(step)
    direction[moving] = step[moving] / length[moving, np.newaxis]
    return np.concatenate(([0.0], np.cumsum(increment))), moving, direction


def _angle_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs((a - b + np.pi) % (2.0 * np.pi) - np.pi)


def covered_prefix(
    executed_t_s,
    executed_p_ned,
    executed_yaw_rad,
    proposal_t_s,
    proposal_p_ned,
    proposal_yaw_rad,
    allow_skip: bool,
    config: ProgressConfig = ProgressConfig(),
) -> ProgressAlignment:
    """The proposal prefix already covered by the motion flown since the capture time.

    ``executed_*``: samples of the committed reference tau^- on [t_n, t_h]: times (m,) strictly
    increasing seconds on the executor clock, m >= 2, the first equal to t_n; positions (m, 3) NED
    metres in the world frame W; yaws (m,) radians in NED, wrapped or not.
    ``proposal_*``: the lifted proposal's body samples at t_n + delta_k: times (n,) (the first
    t_n), positions (n, 3) NED metres in W, yaws (n,) radians; index 0 is the capture pose.
    ``allow_skip``: whether the task context (mission manager) permits skipping at all, e.g. False
    when a repetition count or a passage must be flown again in full.
    Raises InvalidSizeError, NonFiniteError, NotIncreasingError for malformed arrays and
    InvalidArgumentError when the start times differ or ``config`` is not a ProgressConfig.
    """
    if not isinstance(config, ProgressConfig):
        raise InvalidArgumentError(f"config must be a ProgressConfig, got {type(config).__name__}")
    exec_t, exec_p, exec_yaw = _check_path("executed", executed_t_s, executed_p_ned, executed_yaw_rad)
    prop_t, prop_p, prop_yaw = _check_path("proposal", proposal_t_s, proposal_p_ned, proposal_yaw_rad)
    if abs(prop_t[0] - exec_t[0]) > START_TIME_TOLERANCE_S:
        raise InvalidArgumentError(
            f"executed motion must start at the capture time: executed_t_s[0] = {exec_t[0]}, "
            f"proposal_t_s[0] = {prop_t[0]}"
        )

    # Sample 0 is the capture pose, the vehicle's estimate at t_n; the executed motion starts at
    # the committed reference there. Their difference is the tracking error at capture, known
    # exactly and no error of the model's: both paths are compared from a common start.
    capture_offset = prop_p[0] - exec_p[0]
    prop_p = prop_p - capture_offset
    exec_s, exec_moving, exec_dir = _progress(exec_t, exec_p, config)
    prop_s, prop_moving, prop_dir = _progress(prop_t, prop_p, config)
    prop_s.setflags(write=False)
    executed_progress = float(exec_s[-1])

    capture_offset_m = float(np.linalg.norm(capture_offset))

    def result(covered: int, reason: str, diverged: int | None = None, detail: str = "") -> ProgressAlignment:
        return ProgressAlignment(covered, executed_progress, prop_s, reason, diverged, detail,
                                 capture_offset_m=capture_offset_m)

    if not allow_skip:
        return result(0, "skip_not_allowed", detail="task context does not allow skipping")
    prefix = _prefix_match(exec_s, exec_p, exec_yaw, exec_moving, exec_dir, prop_s, prop_p, prop_yaw, prop_moving,
                           prop_dir, config)
    projection = _projection(exec_p[-1], exec_moving[-1], exec_dir[-1], executed_progress, prop_s, prop_p,
                             prop_moving, prop_dir, config)
    if projection is not None:
        sigma, distance = projection
        projected = int(np.searchsorted(prop_s, sigma + 1e-12, side="right")) - 1
        if projected > prefix[0] and projected < prop_s.shape[0] - 1:
            detail = (f"the vehicle projects onto the proposal at progress {sigma:.3f} m, {distance:.3f} m away; "
                      f"the prefix match: {prefix[3] or prefix[1]}")
            return ProgressAlignment(projected, executed_progress, prop_s, "projected", prefix[2], detail, sigma,
                                     distance, capture_offset_m)
    covered, reason, diverged, detail = prefix
    return ProgressAlignment(covered, executed_progress, prop_s, reason, diverged, detail,
                             None if projection is None else projection[0],
                             None if projection is None else projection[1], capture_offset_m)


def _prefix_match(exec_s, exec_p, exec_yaw, exec_moving, exec_dir, prop_s, prop_p, prop_yaw, prop_moving, prop_dir,
                  config: ProgressConfig) -> tuple[int, str, int | None, str]:
    """(covered index, reason, diverged index, detail) of the sample-by-sample match at equal
    progress (module doc)."""
    executed_progress = float(exec_s[-1])
    # Samples whose progress the executed motion reached: a prefix, since progress is monotone.
    reached = int(np.searchsorted(prop_s, executed_progress + config.progress_tolerance_m, side="right"))

    # Executed path at the proposal's progress values (np.interp clamps at the executed end).
    at_p = np.stack([np.interp(prop_s[:reached], exec_s, exec_p[:, axis]) for axis in range(3)], axis=1)
    position_error = np.linalg.norm(at_p - prop_p[:reached], axis=1)
    yaw_error = _angle_difference(np.interp(prop_s[:reached], exec_s, exec_yaw), prop_yaw[:reached])

    # Executed segment arriving at each P_k (k >= 1), compared with proposal segment k-1 -> k.
    probe = prop_s[1:reached] - _MODE_PROBE * np.maximum(1.0, prop_s[1:reached])
    segment = np.clip(np.searchsorted(exec_s, probe, side="left") - 1, 0, exec_s.shape[0] - 2)
    same_mode = exec_moving[segment] == prop_moving[: reached - 1]
    both_moving = same_mode & prop_moving[: reached - 1]
    direction_error = np.arccos(
        np.clip(np.einsum("ij,ij->i", exec_dir[segment], prop_dir[: reached - 1]), -1.0, 1.0)
    )
    heading_error = np.where(both_moving, direction_error, yaw_error[1:])

    for k in range(reached):
        if position_error[k] > config.position_tolerance_m:
            detail = f"position differs by {position_error[k]:.3f} m at equal progress {prop_s[k]:.3f} m"
        elif k == 0 and yaw_error[0] > config.heading_tolerance_rad:
            detail = f"capture yaw differs from the executed start yaw by {yaw_error[0]:.3f} rad"
        elif k > 0 and not same_mode[k - 1]:
            kinds = ("hovers", "moves")
            detail = (
                f"proposal {kinds[int(prop_moving[k - 1])]} but the executed motion "
                f"{kinds[int(exec_moving[segment[k - 1]])]} at progress {prop_s[k]:.3f} m"
            )
        elif k > 0 and heading_error[k - 1] > config.heading_tolerance_rad:
            what = "direction of motion" if both_moving[k - 1] else "yaw"
            detail = f"{what} differs by {heading_error[k - 1]:.3f} rad at progress {prop_s[k]:.3f} m"
        else:
            continue
        return max(k - 1, 0), "diverged_at_k", k, f"sample {k}: {detail}"

    if reached == 1:
        return 0, "no_motion", None, f"executed progress {executed_progress:.3f} m < sample 1 at {prop_s[1]:.3f} m"
    if reached == prop_s.shape[0]:
        return reached - 1, "fully_covered", None, ""
    return reached - 1, "covered", None, ""


def _projection(x_ned: np.ndarray, moving: bool, direction: np.ndarray, executed_progress: float,
                prop_s: np.ndarray, prop_p: np.ndarray, prop_moving: np.ndarray, prop_dir: np.ndarray,
                config: ProgressConfig) -> tuple[float, float] | None:
    """(progress, distance) of the proposal's point abeam of the vehicle at t_h (module doc): where
    the proposal first reaches the plane through ``x_ned`` normal to the executed ``direction``,
    within the progress window; None when that point does not count. Abeam rather than nearest: a proposal that diverges sideways has its
    nearest point behind the vehicle by the offset times the slope."""
    if not moving:
        return None
    limit = config.projection_window * executed_progress + config.progress_tolerance_m
    segments = min(int(np.searchsorted(prop_s, limit, side="left")), prop_s.shape[0] - 1)
    if segments == 0:
        return None
    ahead = (prop_p[: segments + 1] - x_ned) @ direction  # signed distance ahead of the vehicle
    # The proposal's first arrival at the plane: later crossings are the proposal coming back,
    # and a hover of the proposal at the vehicle's position comes before the arrival's end.
    arrived = np.flatnonzero(ahead >= 0.0)
    if arrived.size == 0 or arrived[0] == 0:
        return None
    k = int(arrived[0])
    u = -ahead[k - 1] / (ahead[k] - ahead[k - 1])
    sigma = float(prop_s[k - 1] + u * (prop_s[k] - prop_s[k - 1]))
    distance = float(np.linalg.norm(prop_p[k - 1] + u * (prop_p[k] - prop_p[k - 1]) - x_ned))
    heading = float(np.arccos(np.clip(prop_dir[k - 1] @ direction, -1.0, 1.0)))
    if (not prop_moving[k - 1] or sigma > limit or heading > config.projection_heading_tolerance_rad
            or distance > config.position_tolerance_m + config.position_tolerance_per_m * sigma):
        return None
    return sigma, distance
