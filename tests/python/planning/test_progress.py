"""Progress-aware connection: a proposal prefix is skipped only where the executed motion covered
it by monotone progress, never because time passed and never by mere proximity.

Unless a test says otherwise: proposal samples every 5/38 s = 0.1316 s over 5 s, default config
(position 0.5 m, heading 0.35 rad, stationary below 0.2 m/s, 1 m of progress per hover second,
progress tolerance 0.02 m), executed motion sampled at 100 Hz.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError, NotIncreasingError
from diffwam_exec.planning.progress import ProgressConfig, covered_prefix

T_N = 100.0  # capture time on the executor clock (s)
PROPOSAL_T = T_N + np.linspace(0.0, 5.0, 39)
DT = 5.0 / 38.0
START = np.array([3.0, -2.0, -5.0])  # NED, 5 m above ground


def executed_times(duration_s: float, rate_hz: float = 100.0) -> np.ndarray:
    return T_N + np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)) + 1)


def align(exec_t, exec_p, exec_yaw, prop_p, prop_yaw, allow_skip=True, **kwargs):
    return covered_prefix(exec_t, exec_p, exec_yaw, PROPOSAL_T, prop_p, prop_yaw, allow_skip, **kwargs)


def wrapped(yaw) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(yaw)))


def straight(t_rel: np.ndarray, speed: float, direction=(1.0, 0.0, 0.0)) -> np.ndarray:
    d = np.asarray(direction) / np.linalg.norm(direction)
    return START + speed * t_rel[:, None] * d


def circle(t_rel: np.ndarray, radius: float = 1.5, period_s: float = 5.0) -> np.ndarray:
    """Orbit starting at START heading north, centre to the east; full circle in period_s."""
    theta = 2.0 * np.pi * t_rel / period_s
    return START + radius * np.stack([np.sin(theta), 1.0 - np.cos(theta), np.zeros_like(theta)], axis=1)


# --- orbit: proximity would skip it all -------------------------------------------------------


def test_orbit_while_hovering_skips_nothing_although_the_orbit_ends_at_the_vehicle():
    prop_p = circle(PROPOSAL_T - T_N)
    exec_t = executed_times(1.0)
    exec_p = np.repeat(START[None], exec_t.size, axis=0)
    # Proximity trap: the orbit's last sample is where the vehicle hovers.
    assert np.linalg.norm(prop_p[-1] - exec_p[-1]) < 1e-9
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    # 1 s of hover is 1 m of progress, past sample 1 (chord 0.248 m), so this is not "no_motion":
    # sample 1 moves while the vehicle hovered.
    assert out.executed_progress == pytest.approx(1.0)
    assert out.covered_index == 0
    assert (out.reason, out.diverged_index) == ("diverged_at_k", 1)


def test_orbit_after_flying_its_first_quarter_covers_exactly_the_quarter():
    # Executed: the same circle for 1.25 s, a quarter (arc 2.356 m). Proposal chords are
    # 2 r sin(pi/38) = 0.2478 m, so a quarter is 9.5 samples: 9 covered (P = 2.230 m), 10 not
    # (P = 2.478 m), and certainly not the orbit's end that lies 2.1 m away.
    exec_t = executed_times(1.25)
    out = align(exec_t, circle(exec_t - T_N), np.zeros(exec_t.size), circle(PROPOSAL_T - T_N), np.zeros(39))
    assert out.executed_progress == pytest.approx(np.pi * 1.5 / 2.0, rel=1e-4)
    assert (out.covered_index, out.reason) == (9, "covered")


# --- straight continuation: progress, not time ------------------------------------------------


@pytest.mark.parametrize(
    "speed, duration, expected",
    [
        # 2 m flown; samples every 0.263 m: k = 7 at 1.842 m is within, k = 8 at 2.105 m is not.
        (2.0, 1.0, 7),
        # Same 2 m flown in twice the time: elapsed time must not matter.
        (1.0, 2.0, 7),
        # 4 m flown: 4 / 0.263 = 15.2.
        (2.0, 2.0, 15),
    ],
)
def test_straight_continuation_covers_the_samples_within_the_distance_flown(speed, duration, expected):
    direction = (1.0, 1.0, -0.2)  # north-east, climbing
    prop_p = straight(PROPOSAL_T - T_N, 2.0, direction)
    exec_t = executed_times(duration)
    out = align(exec_t, straight(exec_t - T_N, speed, direction), np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert out.executed_progress == pytest.approx(speed * duration)
    assert (out.covered_index, out.reason) == (expected, "covered")


@pytest.mark.parametrize("direction", [(-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], ids=["back", "sideways"])
def test_vehicle_that_went_another_way_covers_nothing(direction):
    # 1 m/s: at sample 1 (0.132 m of progress) the positions are at most 0.263 m apart, inside the
    # position tolerance, so it is the direction of motion (off by pi or pi/2) that rejects it.
    prop_p = straight(PROPOSAL_T - T_N, 1.0, (1.0, 0.0, 0.0))
    exec_t = executed_times(1.0)
    out = align(exec_t, straight(exec_t - T_N, 1.0, direction), np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (0, "diverged_at_k", 1)
    assert "direction of motion" in out.detail


def test_a_capture_pose_beside_the_reference_is_compared_by_the_motion_from_it():
    # The vehicle was 1 m east of the reference it followed when the image was taken (a tracking
    # error), and then flew parallel to the proposal for 1 s: that is 2 m of the task done. Sample
    # 0 is the capture pose, so the offset is known exactly and is not the model's error.
    prop_p = straight(PROPOSAL_T - T_N, 2.0)
    exec_t = executed_times(1.0)
    exec_p = straight(exec_t - T_N, 2.0) + np.array([0.0, 1.0, 0.0])
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert (out.covered_index, out.reason) == (7, "covered")  # delta_7 = 0.921 s <= 1 s < delta_8
    assert out.capture_offset_m == pytest.approx(1.0)
    # The same offset does not hide motion nobody flew: flown east instead of north.
    exec_p = straight(exec_t - T_N, 2.0, (0.0, 1.0, 0.0)) + np.array([0.0, 1.0, 0.0])
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (0, "diverged_at_k", 1)


def test_a_proposal_that_departs_sideways_from_a_common_start_establishes_no_progress():
    # From the capture pose the proposal drifts east at 1 m/s while the vehicle flew north:
    # abeam of the vehicle after 2 m it is 1 m east, beyond a model's error after 2 m (0.5 + 0.2 x
    # 2 = 0.9 m), and its direction departs by 27 degrees from the first sample.
    prop_p = START + np.stack([2.0 * (PROPOSAL_T - T_N), 1.0 * (PROPOSAL_T - T_N), np.zeros(39)], axis=1)
    exec_t = executed_times(1.0)
    out = align(exec_t, straight(exec_t - T_N, 2.0), np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (0, "diverged_at_k", 1)
    assert out.projected_progress is None
    # Half that drift (0.5 m abeam, 14 degrees) is within a model's error: covered by projection.
    prop_p = START + np.stack([2.0 * (PROPOSAL_T - T_N), 0.5 * (PROPOSAL_T - T_N), np.zeros(39)], axis=1)
    out = align(exec_t, straight(exec_t - T_N, 2.0), np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert out.covered_index >= 6 and out.reason in ("covered", "projected")


# --- S-curve ----------------------------------------------------------------------------------


def s_curve(t_rel: np.ndarray, amplitude_m: float = 3.0) -> np.ndarray:
    """North at 2 m/s with a smooth lane change of ``amplitude_m`` to the east over 5 s:
    east = A (u - sin(2 pi u) / (2 pi)), u = t / 5; heading 0 at both ends, 31 deg at u = 0.5
    for A = 3 m."""
    u = t_rel / 5.0
    east = amplitude_m * (u - np.sin(2.0 * np.pi * u) / (2.0 * np.pi))
    return START + np.stack([2.0 * t_rel, east, np.zeros_like(t_rel)], axis=1)


def test_s_curve_flown_for_two_seconds_covers_the_samples_of_those_two_seconds():
    # Same path with the same timing: sample k is covered iff delta_k <= 2 s, i.e. k <= 15
    # (1.974 s); k = 16 (2.105 s) lies 0.3 m of progress beyond.
    exec_t = executed_times(2.0)
    out = align(exec_t, s_curve(exec_t - T_N), np.zeros(exec_t.size), s_curve(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.reason) == (15, "covered")


def test_s_curve_not_taken_diverges_where_the_lane_change_departs():
    # The vehicle flew straight north for 2 s (4 m, beyond sample 15). A lane change of 4.5 m or
    # more departs further than a model's error: abeam of the vehicle it is 1.38 m or more to the
    # east (tolerance 0.5 + 0.2 x 4.3 m of progress = 1.36 m), so only the prefix flown alike is
    # covered: up to the sample before the lane change's direction or offset departs.
    exec_t = executed_times(2.0)
    exec_p = straight(exec_t - T_N, 2.0)
    for amplitude, last_matching in ((4.5, 8), (6.0, 7), (8.0, 6)):
        out = align(exec_t, exec_p, np.zeros(exec_t.size), s_curve(PROPOSAL_T - T_N, amplitude), np.zeros(39))
        assert (out.covered_index, out.reason, out.projected_progress) == (last_matching, "diverged_at_k", None)
        assert out.diverged_index == out.covered_index + 1


def test_a_lane_change_within_the_model_error_is_covered_abeam_of_the_vehicle():
    # The 3 m lane change: the prefix match stops at sample 12 (0.514 m off at 3.22 m), but abeam
    # of the vehicle (4 m north) the proposal is 0.92 m east, within a model's error at 4.16 m of
    # progress (1.33 m): the vehicle is that far along the task, and the connection joins the lane
    # change ahead of it (after sample 15 at 4.10 m) instead of turning back to sample 11.
    exec_t = executed_times(2.0)
    out = align(exec_t, straight(exec_t - T_N, 2.0), np.zeros(exec_t.size), s_curve(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (15, "projected", 12)
    assert out.projected_progress == pytest.approx(4.1617, abs=1e-3)
    assert out.projection_distance_m == pytest.approx(0.9199, abs=1e-3)
    assert out.proposal_progress[15] <= out.projected_progress < out.proposal_progress[16]


# --- hover, then move -------------------------------------------------------------------------


def hover_then_north(t_rel: np.ndarray, hover_s: float = 1.0, speed: float = 2.0) -> np.ndarray:
    return straight(np.maximum(t_rel - hover_s, 0.0), speed)


def test_half_second_of_hover_covers_only_the_first_half_second_of_a_hover():
    # 0.5 s of hover = 0.5 m of progress; hover samples are 0.1316 m apart: k = 3 (0.395 s) is
    # covered, k = 4 (0.526 s) is not.
    exec_t = executed_times(0.5)
    exec_p = np.repeat(START[None], exec_t.size, axis=0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), hover_then_north(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.reason) == (3, "covered")


def test_long_hover_covers_the_proposed_hover_but_none_of_the_move():
    # The proposal hovers on samples 0..7 (delta_7 = 0.921 s); segment 7 -> 8 already moves
    # (the move starts at 1 s). Hovering 2 s covers the hover, then sample 8 moves and the vehicle
    # did not.
    exec_t = executed_times(2.0)
    exec_p = np.repeat(START[None], exec_t.size, axis=0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), hover_then_north(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (7, "diverged_at_k", 8)


def test_proposal_hovering_while_the_vehicle_flew_covers_nothing():
    # The vehicle flew 0.5 m north while the proposal asks to hover first.
    exec_t = executed_times(0.5)
    exec_p = straight(exec_t - T_N, 1.0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), hover_then_north(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.diverged_index) == (0, 1)


@pytest.mark.parametrize(
    "vehicle_turned, rate_hz, expected", [(True, 100.0, 7), (True, 5.0, 7), (False, 100.0, 1)]
)
def test_turn_in_place_is_covered_only_by_turning(vehicle_turned, rate_hz, expected):
    # Proposal: hover and yaw from 3.0 rad by +pi/2 over 1 s (through the +-pi wrap at 0.09 s),
    # then hold. Turning alike for 1 s covers samples 0..7 (delta_7 = 0.921 s; 8 is at 1.053 s of
    # progress), also when sampled at 5 Hz, where sample 1 falls between executed samples on
    # either side of the wrap. Not turning: the yaw gap pi/2 * delta_k exceeds 0.35 rad first at
    # k = 2 (0.41 rad).
    def yaw(t_rel):
        return wrapped(3.0 + np.pi / 2.0 * np.minimum(t_rel, 1.0))

    exec_t = executed_times(1.0, rate_hz)
    exec_p = np.repeat(START[None], exec_t.size, axis=0)
    exec_yaw = yaw(exec_t - T_N) if vehicle_turned else np.full(exec_t.size, 3.0)
    prop_p = np.repeat(START[None], 39, axis=0)
    out = align(exec_t, exec_p, exec_yaw, prop_p, yaw(PROPOSAL_T - T_N))
    assert out.covered_index == expected


# --- figure eight: the crossing is passed twice -----------------------------------------------


def figure_eight(t_rel: np.ndarray, size: float = 2.0) -> np.ndarray:
    """Lemniscate of Gerono, one full eight in 5 s starting on the west lobe at phase -pi/4:
    crossing at START + (0, 0) at phase 0 (t = 0.625 s) and again at phase pi (t = 3.125 s)."""
    phase = -np.pi / 4.0 + 2.0 * np.pi * t_rel / 5.0
    offset = np.stack([size * np.sin(phase), size / 2.0 * np.sin(2.0 * phase), np.zeros_like(phase)], axis=1)
    return START + offset[:, [1, 0, 2]]  # lobes west/east of the crossing


def test_figure_eight_never_jumps_to_the_second_pass_of_the_crossing():
    prop_p = figure_eight(PROPOSAL_T - T_N)
    crossing = START
    exec_t = executed_times(0.625)  # flew the proposal's path up to the first crossing
    exec_p = figure_eight(exec_t - T_N)
    assert np.linalg.norm(exec_p[-1] - crossing) < 1e-9
    # Proximity trap: second-pass samples 23 and 24 are as close to the vehicle as first-pass 4, 5.
    second_pass = np.linalg.norm(prop_p[[23, 24]] - exec_p[-1], axis=1)
    first_pass = np.linalg.norm(prop_p[[4, 5]] - exec_p[-1], axis=1)
    assert np.all(second_pass < 0.4) and np.allclose(np.sort(second_pass), np.sort(first_pass), atol=1e-9)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    # Sample 4 (0.526 s) precedes the crossing; 5 (0.658 s) is 0.117 m of progress past it.
    assert (out.covered_index, out.reason) == (4, "covered")


# --- task context, degenerate motion, full coverage ------------------------------------------


def test_task_context_that_forbids_skipping_skips_nothing():
    prop_p = straight(PROPOSAL_T - T_N, 2.0)
    exec_t = executed_times(1.0)
    args = (exec_t, straight(exec_t - T_N, 2.0), np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert align(*args, allow_skip=True).covered_index == 7  # the same motion is otherwise covered
    out = align(*args, allow_skip=False)
    assert (out.covered_index, out.reason) == (0, "skip_not_allowed")
    assert out.executed_progress == pytest.approx(2.0)


def test_too_little_executed_progress_is_no_motion():
    exec_t = executed_times(0.1)  # 0.1 s of hover: 0.1 m of progress, sample 1 is at 0.1316 m
    exec_p = np.repeat(START[None], exec_t.size, axis=0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), np.repeat(START[None], 39, axis=0), np.zeros(39))
    assert (out.covered_index, out.reason) == (0, "no_motion")


def test_executed_motion_beyond_the_horizon_covers_the_whole_proposal():
    exec_t = executed_times(6.0)
    exec_p = straight(exec_t - T_N, 2.0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), straight(PROPOSAL_T - T_N, 2.0), np.zeros(39))
    assert (out.covered_index, out.reason) == (38, "fully_covered")


def test_proposal_progress_is_arc_length_when_moving_and_hover_time_when_hovering():
    hover = np.repeat(START[None], 51, axis=0)
    out = align(executed_times(0.5), hover, np.zeros(51), hover_then_north(PROPOSAL_T - T_N), np.zeros(39))
    p = out.proposal_progress
    np.testing.assert_allclose(p[:8], DT * np.arange(8))  # hover: 1 m per second
    np.testing.assert_allclose(np.diff(p[8:]), 2.0 * DT)  # flight at 2 m/s: arc length
    assert not p.flags.writeable


# --- property: following further never covers less -------------------------------------------

segment = st.tuples(
    st.booleans(),  # hover?
    st.floats(0.5, 3.0),  # speed (m/s) when moving
    st.floats(-0.6, 0.6),  # heading change (rad)
    st.floats(-0.3, 0.3),  # climb rate fraction
    st.floats(-0.5, 0.5),  # yaw change (rad)
    st.integers(1, 4),  # executed samples per proposal segment
)


@settings(max_examples=60, deadline=None)
@given(segments=st.lists(segment, min_size=3, max_size=38), speedup=st.floats(1.0, 2.0), data=st.data())
def test_following_the_proposal_further_never_covers_less(segments, speedup, data):
    # Proposal built segment by segment; the executed motion flies exactly its path, hovering as
    # long where it hovers and flying `speedup` times faster where it moves, sampled more densely.
    n = len(segments) + 1
    prop_t = T_N + DT * np.arange(n)
    prop_p, prop_yaw, exec_t, exec_p, exec_yaw = [START], [0.0], [T_N], [START], [0.0]
    heading = 0.0
    for hover, speed, turn, climb, dyaw, parts in segments:
        heading += turn
        step = np.zeros(3) if hover else speed * DT * np.array([np.cos(heading), np.sin(heading), climb])
        duration = DT if hover else DT / speedup
        for f in np.arange(1, parts + 1) / parts:
            exec_t.append(exec_t[-1] + duration / parts)
            exec_p.append(prop_p[-1] + f * step)
            exec_yaw.append(prop_yaw[-1] + f * dyaw)
        prop_p.append(prop_p[-1] + step)
        prop_yaw.append(prop_yaw[-1] + dyaw)
    prop_p, exec_p, exec_t = np.array(prop_p), np.array(exec_p), np.array(exec_t)

    m = len(exec_t)
    short = data.draw(st.integers(2, m))
    long = data.draw(st.integers(short, m))
    results = [
        covered_prefix(exec_t[:j], exec_p[:j], wrapped(exec_yaw[:j]), prop_t, prop_p, wrapped(prop_yaw), True)
        for j in (short, long)
    ]
    assert results[0].covered_index <= results[1].covered_index
    for out in results:
        # Exact following: every reached sample matches, and none beyond the executed progress.
        assert out.reason in ("covered", "fully_covered", "no_motion")
        reached = np.flatnonzero(out.proposal_progress <= out.executed_progress + 0.02)
        assert out.covered_index == reached[-1]


# --- bad inputs -------------------------------------------------------------------------------


def good_args():
    exec_t = executed_times(1.0)
    prop_p = straight(PROPOSAL_T - T_N, 2.0)
    exec_p = straight(exec_t - T_N, 2.0)
    return [exec_t, exec_p, np.zeros(exec_t.size), PROPOSAL_T, prop_p, np.zeros(39), True]


@pytest.mark.parametrize(
    "index, value, error, message",
    [
        (0, np.array([T_N]), InvalidSizeError, "executed_t_s"),
        (1, np.zeros((101, 2)), InvalidSizeError, "executed_p_ned"),
        (2, np.zeros(100), InvalidSizeError, "executed_yaw_rad"),
        (4, np.zeros((38, 3)), InvalidSizeError, "proposal_p_ned"),
        (5, np.zeros((39, 1)), InvalidSizeError, "proposal_yaw_rad"),
        (3, np.where(np.arange(39) == 5, PROPOSAL_T[4], PROPOSAL_T), NotIncreasingError, r"t\[5\]"),
        (0, np.where(np.arange(101) == 9, np.nan, executed_times(1.0)), NonFiniteError, "sample 9"),
        (1, np.where(np.arange(303).reshape(101, 3) == 31, np.inf, 0.0), NonFiniteError, "sample 10"),
        (5, np.where(np.arange(39) == 2, np.nan, 0.0), NonFiniteError, "proposal_yaw_rad"),
        (3, PROPOSAL_T + 0.01, InvalidArgumentError, "capture time"),
    ],
)
def test_bad_inputs_raise_typed_errors(index, value, error, message):
    args = good_args()
    args[index] = value
    with pytest.raises(error, match=message):
        covered_prefix(*args)


@pytest.mark.parametrize(
    "field, value",
    [
        ("position_tolerance_m", 0.0),
        ("heading_tolerance_rad", 4.0),
        ("stationary_speed_m_s", -0.1),
        ("hover_progress_speed_m_s", 0.0),
        ("progress_tolerance_m", np.nan),
    ],
)
def test_bad_config_is_rejected(field, value):
    with pytest.raises(InvalidArgumentError, match=field):
        ProgressConfig(**{field: value})


def test_config_of_the_wrong_type_is_rejected():
    with pytest.raises(InvalidArgumentError, match="ProgressConfig"):
        covered_prefix(*good_args(), config={"position_tolerance_m": 1.0})


# --- model error: offset, rotated and scaled proposals ---------------------------------------


def _arc(heading: float, speed: float, rate: float, t_rel: np.ndarray) -> np.ndarray:
    """A level arc from START at ``speed`` with heading ``heading`` turning at ``rate`` rad/s."""
    if abs(rate) < 1e-9:
        return START + speed * t_rel[:, None] * np.array([np.cos(heading), np.sin(heading), 0.0])
    h, r = heading + rate * t_rel, speed / rate
    return START + np.stack([r * (np.sin(h) - np.sin(heading)), -r * (np.cos(h) - np.cos(heading)),
                             np.zeros_like(h)], axis=1)


def _erroneous_proposal(heading, speed, turn_rate, rotation, scale, bend_m, sigma_m, noise) -> np.ndarray:
    """The arc as a model would propose it (Imperfections' errors): rotated about the capture pose,
    scaled, bent sideways by ``bend_m`` at the horizon end, plus the source's smooth noise
    sigma (a u + b sin(pi u)) with horizontal a, b = ``noise``."""
    c, s = np.cos(rotation), np.sin(rotation)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    u = (PROPOSAL_T - T_N) / 5.0
    side = np.array([-np.sin(heading), np.cos(heading), 0.0])
    a, b = np.array([noise[0], noise[1], 0.0]), np.array([noise[2], noise[3], 0.0])
    return (START + scale * (_arc(heading, speed, turn_rate, PROPOSAL_T - T_N) - START) @ R.T
            + bend_m * u[:, None] * side + sigma_m * (u[:, None] * a + np.sin(np.pi * u)[:, None] * b))


def _along_flown_path(heading, speed, turn_rate, prop_p) -> np.ndarray:
    """How far along the flown path (continued) each proposal sample lies, by its nearest point (m)."""
    dense_t = np.linspace(0.0, 8.0, 8001)
    dense = _arc(heading, speed, turn_rate, dense_t)
    return speed * dense_t[np.argmin(np.linalg.norm(prop_p[:, None, :] - dense[None], axis=2), axis=1)]


def _align_erroneous(speed, flown_s, heading, rotation, scale, bend_m, turn_rate, noise):
    """The alignment of an erroneous proposal of the arc against the arc flown for ``flown_s``,
    and how far along the flown path each proposal sample lies."""
    exec_t = executed_times(flown_s)
    exec_p = _arc(heading, speed, turn_rate, exec_t - T_N)
    prop_p = _erroneous_proposal(heading, speed, turn_rate, rotation, scale, bend_m, 0.25, noise)
    out = align(exec_t, exec_p, wrapped(heading + turn_rate * (exec_t - T_N)), prop_p,
                wrapped(heading + turn_rate * (PROPOSAL_T - T_N)))
    return out, _along_flown_path(heading, speed, turn_rate, prop_p)


model_error = dict(speed=st.floats(0.6, 2.0), flown_s=st.floats(0.6, 1.8), heading=st.floats(-np.pi, np.pi),
                   turn_rate=st.floats(-0.15, 0.15), scale=st.floats(0.84, 1.16),
                   noise=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))


@settings(max_examples=80, deadline=None)
@given(rotation=st.floats(-0.1, 0.1), bend_m=st.floats(-0.5, 0.5), **model_error)
def test_a_proposal_with_model_like_error_is_covered_within_one_sample(speed, flown_s, heading, rotation, scale,
                                                                       bend_m, turn_rate, noise):
    # The vehicle flew a gentle arc for flown_s. The proposal describes the same task with
    # Imperfections.model_like()'s errors (the scale error twice): rotated about the capture pose
    # by up to 0.1 rad (a 0.5 m disagreement about a target 5 m away), scaled by up to 16 %, bent
    # sideways by up to 0.5 m at the horizon end, and noise of sigma 0.25 m within 1 standard
    # deviation. Truth: the last sample that lies, along the flown path, not beyond the distance
    # flown; the covered index is within one sample of it.
    out, along = _align_erroneous(speed, flown_s, heading, rotation, scale, bend_m, turn_rate, noise)
    truth = int(np.flatnonzero(along <= speed * flown_s + 1e-9).max())
    assert abs(out.covered_index - truth) <= 1, (out.covered_index, truth, out.reason, out.detail)


@settings(max_examples=80, deadline=None)
@given(rotation=st.floats(-0.2, 0.2), bend_m=st.floats(-1.0, 1.0), **model_error)
def test_a_proposal_with_twice_the_model_error_is_covered_near_where_the_vehicle_is(
        speed, flown_s, heading, rotation, scale, bend_m, turn_rate, noise):
    # The offset, rotation and scale errors at twice Imperfections.model_like(): rotated
    # by up to 0.2 rad, scaled by up to 16 %, bent sideways by up to 1 m at the horizon end, with
    # the model-like noise (sigma 0.25 m within 1 standard deviation). Its first samples leave the
    # capture pose up to 40 degrees off the flown direction, as consecutive model answers do, and
    # the sample-by-sample match gives up at sample 1 (a turn back to the proposal's start).
    # Where along the task a sideways-displaced sample lies is ambiguous by its offset times the
    # slope, so the bound is on distance: the covered sample lies, along the flown path, within
    # 25 % of the distance flown (or one sample) of the vehicle, and never beyond the progress
    # window.
    out, along = _align_erroneous(speed, flown_s, heading, rotation, scale, bend_m, turn_rate, noise)
    flown = speed * flown_s
    spacing = float(np.max(np.diff(along[: out.covered_index + 2]))) if out.covered_index < 38 else 0.0
    assert abs(along[out.covered_index] - flown) <= max(0.25 * flown, spacing) + 1e-9, (
        out.covered_index, along[out.covered_index], flown, out.reason, out.detail)
    assert out.proposal_progress[out.covered_index] <= 1.5 * out.executed_progress + 0.02


def test_the_projection_never_reaches_past_the_distance_flown():
    # An orbit that returns to where the vehicle is after 1.2 m of flight along another line: the
    # vehicle's position is on the orbit's end, but only 1.5 x 1.2 m of the orbit is searched.
    exec_t = executed_times(1.2)
    exec_p = straight(exec_t - T_N, 1.0, (0.0, -1.0, 0.0))  # west, while the orbit starts north
    prop_p = circle(PROPOSAL_T - T_N, radius=0.19, period_s=5.0)  # returns to START every 5 s
    prop_p = prop_p + (exec_p[-1] - START) * (PROPOSAL_T - T_N)[:, None] / 5.0  # ends at the vehicle
    assert np.linalg.norm(prop_p[-1] - exec_p[-1]) < 1e-9
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    limit = 1.5 * out.executed_progress + 0.02
    assert out.proposal_progress[out.covered_index] <= limit
    assert out.covered_index < 38
