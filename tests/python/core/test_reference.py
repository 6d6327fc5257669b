"""References against scipy's CubicSpline, and the reference contract (span, joins, retiming)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from diffwam_exec import CameraExtrinsic, Pose, Proposal, lift_proposal
from reference import numpy_extrema
from diffwam_exec.core import Reference
from diffwam_exec.errors import (
    DiscontinuityError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
    OutOfRangeError,
)
from diffwam_exec.planning.trajectory import (
    SPLINE_OVERSHOOT_BOUND,
    ContinuityTolerance,
    concatenate,
    reference_from_lifted_proposal,
    sample_reference,
)


def wrap(angle):
    return np.angle(np.exp(1j * np.asarray(angle)))


@st.composite
def sampled_motion(draw):
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(2, 45))
    t = np.cumsum(rng.uniform(0.02, 0.4, size=n)) + rng.uniform(-1e3, 1e3)
    p = np.cumsum(rng.normal(scale=0.8, size=(n, 3)), axis=0) + rng.uniform(-100, 100, size=3)
    yaw = wrap(np.cumsum(rng.normal(scale=0.6, size=n)))  # wrapped samples of a turning vehicle
    return t, p, yaw


@settings(max_examples=1000, deadline=None)
@given(sampled_motion())
def test_spline_equals_scipy_not_a_knot(motion):
    t, p, yaw = motion
    reference = Reference.cubic_spline(t, p, yaw)
    assert reference.start_s == t[0] and reference.expiry_s == t[-1]
    times = np.concatenate([t, np.linspace(t[0], t[-1], 50)])
    samples = reference.evaluate_many(times)
    expected = CubicSpline(t, np.column_stack([p, np.unwrap(yaw)]), bc_type="not-a-knot")
    scale = 1.0 + np.abs(p).max()
    for derivative, columns in enumerate((slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12))):
        np.testing.assert_allclose(samples[:, columns], expected(times, derivative)[:, :3], rtol=1e-9,
                                   atol=1e-9 * scale * 10**derivative)
    np.testing.assert_allclose(wrap(samples[:, 12] - expected(times)[:, 3]), 0.0, atol=1e-9)
    np.testing.assert_allclose(samples[:, 13], expected(times, 1)[:, 3], rtol=1e-9, atol=1e-8)
    assert np.all((samples[:, 12] > -np.pi) & (samples[:, 12] <= np.pi))


def distance_to_polyline(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    best = np.full(points.shape[0], np.inf)
    for a, b in zip(vertices[:-1], vertices[1:]):
        ab = b - a
        if ab @ ab == 0:
            continue
        u = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + u[:, None] * ab), axis=1))
    return best


def overshoot(t: np.ndarray, xy: np.ndarray, speed: float) -> float:
    """Largest distance of the reference from the samples' polyline, in units of the distance
    flown between samples."""
    p = np.column_stack([xy, np.full(t.shape[0], -10.0)])
    reference = Reference.cubic_spline(t, p, np.zeros(t.shape[0]))
    dense = reference.evaluate_many(np.linspace(t[0], t[-1], 8001))[:, :2]
    return float(distance_to_polyline(dense, xy).max() / (speed * (t[1] - t[0])))


T = np.linspace(0.0, 5.0, 39)
SPEED = 5.0


@pytest.mark.parametrize("corner_s", np.linspace(T[18], T[20], 17))
def test_square_corner_overshoot_is_bounded(corner_s):
    xy = np.column_stack([SPEED * np.minimum(T, corner_s), SPEED * np.maximum(0.0, T - corner_s)])
    assert overshoot(T, xy, SPEED) <= SPLINE_OVERSHOOT_BOUND


@pytest.mark.parametrize("leg_s", [0.3, 0.5, 1.0, 2.0])
@pytest.mark.parametrize("first_turn_s", [T[10], T[10] + 0.05, T[11] - 0.03])
@pytest.mark.parametrize("direction", [1.0, -1.0])  # Z (same-side turns) and S (opposite turns)
def test_z_and_s_turns_overshoot_is_bounded(leg_s, first_turn_s, direction):
    second_turn_s = first_turn_s + leg_s
    x = np.where(T < first_turn_s, SPEED * T,
                 np.where(T < second_turn_s, SPEED * first_turn_s, SPEED * (T - leg_s)))
    y = np.where(T < first_turn_s, 0.0, np.where(T < second_turn_s, SPEED * (T - first_turn_s), SPEED * leg_s))
    if direction < 0:  # second turn the other way: east, north, then west
        x = np.where(T < second_turn_s, x, SPEED * first_turn_s - SPEED * (T - second_turn_s))
    assert overshoot(T, np.column_stack([x, direction * y]), SPEED) <= SPLINE_OVERSHOOT_BOUND


def test_a_smooth_s_curve_is_followed_closely():
    y = 2.0 * np.sin(2 * np.pi * T / 5 * 1.5)
    reference = Reference.cubic_spline(T, np.column_stack([SPEED * T, y, np.zeros_like(T)]), np.zeros_like(T))
    tt = np.linspace(0, 5, 2001)
    np.testing.assert_allclose(reference.evaluate_many(tt)[:, 1], 2.0 * np.sin(2 * np.pi * tt / 5 * 1.5), atol=2e-3)


def test_span_is_enforced_and_a_bad_batch_writes_nothing():
    reference = Reference.cubic_spline([1.0, 2.0, 3.0], np.zeros((3, 3)), [0.0, 0.1, 0.2])
    with pytest.raises(OutOfRangeError, match="outside the reference"):
        reference.evaluate(3.0 + 1e-9)
    with pytest.raises(OutOfRangeError):
        reference.evaluate(0.999)
    with pytest.raises(NonFiniteError):
        reference.evaluate(np.nan)
    with pytest.raises(OutOfRangeError, match="time index 2"):
        reference.evaluate_many([1.5, 2.5, 4.0])
    reference.evaluate(3.0)  # the expiry itself is inside


def test_bad_samples():
    with pytest.raises(NotIncreasingError):
        Reference.cubic_spline([0.0, 1.0, 1.0], np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(NonFiniteError):
        Reference.cubic_spline([0.0, 1.0, 2.0], [[0, 0, 0], [0, np.inf, 0], [0, 0, 0]], np.zeros(3))
    with pytest.raises(InvalidSizeError):
        Reference.cubic_spline([0.0, 1.0, 2.0], np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(InvalidSizeError):
        Reference.cubic_spline([0.0], np.zeros((1, 3)), np.zeros(1))


def test_polynomials_round_trip():
    rng = np.random.default_rng(1)
    reference = Reference.cubic_spline(np.arange(6.0), rng.normal(size=(6, 3)), rng.normal(size=6) * 0.3)
    knots, coefficients = reference.polynomials()
    copy = Reference.from_polynomials(knots, coefficients)
    tt = np.linspace(0, 5, 101)
    np.testing.assert_array_equal(copy.evaluate_many(tt), reference.evaluate_many(tt))
    with pytest.raises(InvalidSizeError):
        Reference.from_polynomials(knots, coefficients[:, :3])
    with pytest.raises(NotIncreasingError):
        Reference.from_polynomials(knots[::-1], coefficients)


def segment(t0, t1, p, v, a, j=0.0, yaw=0.0):
    c = np.zeros((1, 4, 4))
    c[0, :3] = [p, v, a / 2, j / 6]
    c[0, 3, 0] = yaw
    return Reference.from_polynomials([t0, t1], c)


def test_concatenation_accepts_continuous_joins_and_names_the_jump():
    first = segment(0.0, 1.0, 0.0, 1.0, 0.0, yaw=3.1)
    joined = concatenate(first, segment(1.0, 2.0, 1.0, 1.0, 0.0, j=2.0, yaw=3.1 - 2 * np.pi))
    assert (joined.start_s, joined.expiry_s, joined.segment_count) == (0.0, 2.0, 2)
    assert sample_reference(joined, 1.5).yaw_rad == pytest.approx(3.1)
    with pytest.raises(DiscontinuityError, match=r"velocity jumps by 0\.8660"):  # 0.5 m/s on 3 axes
        concatenate(first, segment(1.0, 2.0, 1.0, 1.5, 0.0))
    with pytest.raises(DiscontinuityError, match="acceleration jumps"):
        concatenate(first, segment(1.0, 2.0, 1.0, 1.0, 0.4, yaw=3.1))
    with pytest.raises(DiscontinuityError, match="position jumps"):
        concatenate(first, segment(1.0, 2.0, 1.1, 1.0, 0.0, yaw=3.1))
    loose = ContinuityTolerance(position_m=0.2, velocity_m_s=1e-6, acceleration_m_s2=1e-6)
    concatenate(first, segment(1.0, 2.0, 1.1, 1.0, 0.0, yaw=3.1), loose)


def test_retiming_keeps_path_order_and_scales_speed():
    rng = np.random.default_rng(7)
    t = np.linspace(20.0, 25.0, 39)
    reference = Reference.cubic_spline(t, np.cumsum(rng.normal(size=(39, 3)), axis=0), np.linspace(0, 2, 39))
    for factor in (0.5, 1.3):
        retimed = reference.retimed(factor)
        assert retimed.start_s == reference.start_s
        assert retimed.expiry_s == pytest.approx(20.0 + 5.0 / factor)
        tt = np.linspace(20.0, 25.0, 301)
        slow = reference.evaluate_many(tt)
        fast = retimed.evaluate_many(20.0 + (tt - 20.0) / factor)
        np.testing.assert_allclose(fast[:, 0:3], slow[:, 0:3], atol=1e-9)
        np.testing.assert_allclose(fast[:, 3:6], factor * slow[:, 3:6], atol=1e-9)
        np.testing.assert_allclose(fast[:, 6:9], factor**2 * slow[:, 6:9], atol=1e-8)
        np.testing.assert_allclose(fast[:, 13], factor * slow[:, 13], atol=1e-9)


def test_reference_from_a_lifted_proposal_passes_through_the_body_poses():
    poses = np.repeat(np.eye(4)[None], 39, axis=0)
    poses[:, 2, 3] = np.linspace(0.0, 10.0, 39)  # 2 m/s along the optical axis
    lifted = lift_proposal(Proposal(poses), CameraExtrinsic(),
                           Pose.from_rotation_translation(np.eye(3), [1.0, 2.0, -5.0]), t_capture_s=50.0)
    reference = reference_from_lifted_proposal(lifted)
    assert (reference.start_s, reference.expiry_s) == (50.0, 55.0)
    sample = sample_reference(reference, 52.5)
    np.testing.assert_allclose(sample.p_ned, [6.0, 2.0, -5.0], atol=1e-12)
    np.testing.assert_allclose(sample.v_ned, [2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(reference.evaluate_many(lifted.times_s)[:, :3], lifted.p_w_bk, atol=1e-12)


# --- exact extrema (against reference.numpy_extrema) --------------------------------------


@settings(max_examples=300, deadline=None)
@given(sampled_motion())
def test_extrema_match_numpy_roots_and_bound_every_sample(motion):
    t, p, yaw = motion
    reference = Reference.cubic_spline(t, p, yaw)
    peaks, low, high = reference.extrema()
    expected, expected_low, expected_high = numpy_extrema(reference)
    np.testing.assert_allclose(peaks, expected, rtol=1e-9, atol=1e-9)
    assert (low, high) == pytest.approx((expected_low, expected_high), rel=1e-12, abs=1e-9)
    dense = reference.evaluate_many(np.linspace(t[0], t[-1], 4001))
    assert np.all(np.abs(dense[:, 3:12]).reshape(-1, 3, 3).max(axis=0) <= peaks[:, :3] * (1 + 1e-9) + 1e-12)
    assert low - 1e-9 <= dense[:, 2].min() and dense[:, 2].max() <= high + 1e-9


def test_extrema_find_a_cubic_splines_acceleration_peak_between_samples():
    # A cubic spline's acceleration is piecewise linear: its peaks are on the knots. Knots at
    # 0.005 s past a 10 ms grid are missed by sampling; the exact extrema find them.
    t = np.array([0.0, 1.005, 2.005, 3.005, 4.0])
    p = np.column_stack([np.zeros(5), np.zeros(5), -10.0 + np.array([0.0, 1.0, -1.0, 1.0, 0.0])])
    reference = Reference.cubic_spline(t, p, np.zeros(5))
    peaks, _, _ = reference.extrema()
    at_knots = np.abs(reference.evaluate_many(t)[:, 8]).max()
    assert peaks[1, 2] == pytest.approx(at_knots, rel=1e-12)
    grid = np.arange(0.0, 4.0, 0.01)
    assert np.abs(reference.evaluate_many(grid)[:, 8]).max() < at_knots - 1e-4


def test_extrema_of_a_quintic_are_at_the_roots_of_its_derivatives():
    # p(t) = t^5 - 2.5 t^4 + 2 t^3 on [0, 2]: v = 5t^4 - 10t^3 + 6t^2, a = 20t^3 - 30t^2 + 12t,
    # j = 60t^2 - 60t + 12 (peaks at the ends: 12, 132 at t = 2), a at the ends and at
    # t = (3 +- sqrt 3) / 6.
    c = np.zeros((1, 4, 8))
    c[0, 0, [3, 4, 5]] = [2.0, -2.5, 1.0]
    reference = Reference.from_polynomials([0.0, 2.0], c)
    peaks, _, _ = reference.extrema()
    a = lambda x: 20 * x**3 - 30 * x**2 + 12 * x  # noqa: E731
    v = lambda x: 5 * x**4 - 10 * x**3 + 6 * x**2  # noqa: E731
    assert peaks[2, 0] == pytest.approx(132.0)
    assert peaks[1, 0] == pytest.approx(max(abs(a(x)) for x in (0.0, 2.0, (3 - 3**0.5) / 6, (3 + 3**0.5) / 6)))
    assert peaks[0, 0] == pytest.approx(v(2.0))


def test_a_reference_has_one_owner_of_its_handle():
    """Wrapping another reference's handle freed it twice: no public constructor takes a handle,
    a copy is the same (immutable) object, and pickling, which would copy the handle, is refused."""
    import copy
    import gc
    import pickle

    reference = Reference.cubic_spline([0.0, 1.0, 2.0], np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(TypeError, match="not constructed directly"):
        Reference(reference._handle)
    gc.collect()  # the refused object owned nothing: the handle still works
    assert reference.evaluate(1.0)[0] == 0.0
    assert copy.copy(reference) is reference
    assert copy.deepcopy({"plan": reference})["plan"] is reference
    with pytest.raises(TypeError, match="cannot be pickled"):
        pickle.dumps(reference)
    # Every way of making one still gives a working, separately owned reference.
    shifted = reference.shifted(1.0)
    del reference
    gc.collect()
    assert shifted.start_s == 1.0 and shifted.evaluate(2.5)[0] == 0.0


def test_handles_close_explicitly_and_refuse_use_afterwards():
    """close() (or a with block) frees a handle now; a later call is a typed error, not a crash."""
    from diffwam_exec.core import PoseHistory, ProposalLifter
    from diffwam_exec.errors import CoreError, NullPointerError

    with Reference.cubic_spline([0.0, 1.0, 2.0], np.zeros((3, 3)), np.zeros(3)) as reference:
        assert reference.evaluate(0.5)[0] == 0.0
    with pytest.raises(NullPointerError):
        reference.evaluate(0.5)
    reference.close()  # closing twice is harmless
    with ProposalLifter(np.eye(4)) as lifter:
        lifter.lift(np.eye(4), np.tile(np.eye(4), (39, 1, 1)))
    with pytest.raises(NullPointerError):
        lifter.lift(np.eye(4), np.tile(np.eye(4), (39, 1, 1)))
    with PoseHistory() as history:
        history.push(0.0, np.eye(4))
    with pytest.raises(CoreError, match="closed"):
        history.push(1.0, np.eye(4))
