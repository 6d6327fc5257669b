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
from diffwam_exec.progress import ProgressConfig, covered_prefix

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


def test_executed_start_away_from_the_capture_pose_establishes_no_progress():
    prop_p = straight(PROPOSAL_T - T_N, 2.0)
    exec_t = executed_times(1.0)
    exec_p = straight(exec_t - T_N, 2.0) + np.array([0.0, 0.8, 0.0])  # parallel, 0.8 m to the east
    out = align(exec_t, exec_p, np.zeros(exec_t.size), prop_p, np.zeros(39))
    assert (out.covered_index, out.reason, out.diverged_index) == (0, "diverged_at_k", 0)


# --- S-curve ----------------------------------------------------------------------------------


def s_curve(t_rel: np.ndarray) -> np.ndarray:
    """North at 2 m/s with a smooth 3 m lane change to the east over 5 s:
    east = 3 (u - sin(2 pi u) / (2 pi)), u = t / 5; heading 0 at both ends, 31 deg at u = 0.5."""
    u = t_rel / 5.0
    east = 3.0 * (u - np.sin(2.0 * np.pi * u) / (2.0 * np.pi))
    return START + np.stack([2.0 * t_rel, east, np.zeros_like(t_rel)], axis=1)


def test_s_curve_flown_for_two_seconds_covers_the_samples_of_those_two_seconds():
    # Same path with the same timing: sample k is covered iff delta_k <= 2 s, i.e. k <= 15
    # (1.974 s); k = 16 (2.105 s) lies 0.3 m of progress beyond.
    exec_t = executed_times(2.0)
    out = align(exec_t, s_curve(exec_t - T_N), np.zeros(exec_t.size), s_curve(PROPOSAL_T - T_N), np.zeros(39))
    assert (out.covered_index, out.reason) == (15, "covered")


def test_s_curve_not_taken_diverges_where_the_lane_change_departs():
    # The vehicle flew straight north for 2 s (4 m, beyond sample 15). The proposal's east offset
    # is <= 0.17 m and its heading <= 0.25 rad up to sample 8 (1.05 s), so those match; the offset
    # first exceeds 0.5 m at sample 12 (0.51 m at 1.58 s), so 12 is never covered.
    exec_t = executed_times(2.0)
    exec_p = straight(exec_t - T_N, 2.0)
    out = align(exec_t, exec_p, np.zeros(exec_t.size), s_curve(PROPOSAL_T - T_N), np.zeros(39))
    assert out.reason == "diverged_at_k"
    assert 8 <= out.covered_index <= 11
    assert out.diverged_index == out.covered_index + 1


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
