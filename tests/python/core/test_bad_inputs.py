"""Every bad input gets its typed error, carries the core's message, and changes nothing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from diffwam_exec import (
    CameraExtrinsic,
    CoreError,
    EmptyError,
    InvalidArgumentError,
    InvalidSizeError,
    NonFiniteError,
    NotIncreasingError,
    NotRotationError,
    OutOfRangeError,
    Pose,
    PoseHistory,
    Proposal,
    core,
)

I4 = np.eye(4)


def proposal_array(n: int = 39) -> np.ndarray:
    poses = np.repeat(I4[np.newaxis], n, axis=0)
    poses[:, 2, 3] = np.linspace(0.0, 10.0, n)
    return poses


def with_value(array: np.ndarray, index, value) -> np.ndarray:
    out = np.array(array, copy=True)
    out[index] = value
    return out


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("index", [(0, 0), (1, 3), (2, 2)])
def test_non_finite_pose_is_rejected(value, index):
    with pytest.raises(NonFiniteError, match="T_b_c: element"):
        core.se3_compose(I4, with_value(I4, index, value))


@pytest.mark.parametrize(
    "bad",
    [
        with_value(I4, (0, 0), 1.01),  # scaled axis
        with_value(I4, (0, 1), 0.1),  # sheared
        np.diag([1.0, 1.0, -1.0, 1.0]),  # a reflection: orthonormal but det -1
        with_value(I4, (3, 0), 0.5),  # not a homogeneous transform
    ],
)
def test_non_rotation_is_rejected(bad):
    with pytest.raises(NotRotationError):
        core.se3_inverse(bad)
    with pytest.raises(NotRotationError):
        Pose(bad)


def test_rotation_tolerance_is_the_stated_one():
    R = np.eye(4)
    R[0, 0] = 1.0 + 0.9 * core.ROTATION_TOLERANCE / 2  # R^T R - I = ~0.9 tol on the diagonal
    core.se3_check(R)
    R[0, 0] = 1.0 + 1.1 * core.ROTATION_TOLERANCE / 2
    with pytest.raises(NotRotationError, match="not orthonormal"):
        core.se3_check(R)
    core.se3_check(R, tolerance=1e-3)
    with pytest.raises(InvalidArgumentError):
        core.se3_check(I4, tolerance=0.0)


@pytest.mark.parametrize("shape", [(4,), (3, 3), (4, 3), (16,), (1, 4, 4), (4, 4, 1)])
def test_wrong_shapes_are_rejected(shape):
    with pytest.raises(InvalidSizeError, match="expected shape"):
        core.se3_compose(np.zeros(shape), I4)


def test_lifting_bad_inputs():
    good = proposal_array()
    core.lift_proposal_arrays(I4, I4, good)
    with pytest.raises(InvalidSizeError):
        core.lift_proposal_arrays(I4, I4, good[:, :3, :])
    with pytest.raises(InvalidSizeError):
        core.lift_proposal_arrays(I4, I4, np.zeros((0, 4, 4)))
    with pytest.raises(NonFiniteError, match=r"k = 7"):
        core.lift_proposal_arrays(I4, I4, with_value(good, (7, 1, 3), np.nan))
    with pytest.raises(NotRotationError, match=r"k = 3"):
        core.lift_proposal_arrays(I4, I4, with_value(good, (3, 0, 0), 2.0))
    with pytest.raises(InvalidArgumentError, match="identity"):
        core.lift_proposal_arrays(I4, I4, with_value(good, (0, 0, 3), 1.0))
    with pytest.raises(NotRotationError, match="B_T_C"):
        core.lift_proposal_arrays(I4, np.diag([-1.0, 1, 1, 1]), good)
    with pytest.raises(NonFiniteError, match="W_T_B"):
        core.lift_proposal_arrays(with_value(I4, (0, 3), np.inf), I4, good)


def test_proposal_validation():
    good = proposal_array()
    proposal = Proposal(good)
    assert len(proposal) == 39
    np.testing.assert_allclose(proposal.delta_s, np.arange(39) * 5.0 / 38, rtol=0, atol=1e-15)
    delta = proposal.delta_s.copy()
    with pytest.raises(NotIncreasingError, match=r"delta_s\[5\]"):
        Proposal(good, with_value(delta, 5, delta[4]))
    with pytest.raises(NotIncreasingError):
        Proposal(good, delta[::-1] - delta[-1])
    with pytest.raises(InvalidArgumentError, match="must be 0"):
        Proposal(good, delta + 0.1)
    with pytest.raises(NonFiniteError):
        Proposal(good, with_value(delta, 3, np.nan))
    with pytest.raises(InvalidSizeError):
        Proposal(good, delta[:-1])
    with pytest.raises(InvalidSizeError):
        Proposal(good[:1])
    with pytest.raises(NotRotationError):
        Proposal(with_value(good, (4, 1, 1), 0.5))
    with pytest.raises(InvalidArgumentError, match="identity"):
        Proposal(with_value(good, (0, 2, 3), 0.2))
    with pytest.raises(ValueError):  # read-only after validation
        proposal.delta_s[3] = 0.0


def test_pose_history_bad_inputs_leave_it_intact():
    history = PoseHistory(capacity=8, tolerance_s=0.01)
    with pytest.raises(EmptyError):
        history.at(0.0)
    with pytest.raises(EmptyError):
        history.span()
    history.push(1.0, I4)
    history.push(2.0, with_value(I4, (0, 3), 1.0))
    with pytest.raises(NotIncreasingError, match="not after the previous sample"):
        history.push(2.0, I4)
    with pytest.raises(NotIncreasingError):
        history.push(0.5, I4)
    with pytest.raises(NotIncreasingError):
        history.push_many([3.0, 2.5], np.stack([I4, I4]))
    with pytest.raises(NonFiniteError):
        history.push(np.nan, I4)
    with pytest.raises(NotRotationError):
        history.push_many([3.0, 4.0], np.stack([I4, 2 * I4]))
    with pytest.raises(InvalidSizeError):
        history.push_many([3.0, 4.0], np.stack([I4]))
    with pytest.raises(InvalidSizeError):
        history.push(3.0, np.eye(3))
    assert len(history) == 2 and history.span() == (1.0, 2.0)
    with pytest.raises(OutOfRangeError, match="outside the pose history"):
        history.at(0.98)
    with pytest.raises(OutOfRangeError):
        history.at(2.02)
    with pytest.raises(NonFiniteError):
        history.at(np.nan)
    np.testing.assert_array_equal(history.at(2.005), history.at(2.0))  # within tolerance: end sample
    with pytest.raises(InvalidSizeError):
        PoseHistory(capacity=1)
    with pytest.raises(InvalidSizeError):
        PoseHistory(capacity=-5)
    with pytest.raises(InvalidArgumentError):
        PoseHistory(capacity=8, tolerance_s=-1.0)


def test_closed_history_is_an_error_not_a_crash():
    history = PoseHistory()
    history.close()
    history.close()
    with pytest.raises(CoreError, match="closed"):
        history.at(0.0)


def test_quaternion_bad_inputs():
    with pytest.raises(InvalidArgumentError, match="normalised"):
        core.so3_from_quaternion([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(NonFiniteError):
        core.so3_from_quaternion([np.nan, 0.0, 0.0, 1.0])
    with pytest.raises(InvalidSizeError):
        core.so3_from_quaternion([1.0, 0.0, 0.0])
    with pytest.raises(NotRotationError):
        core.so3_to_quaternion(2 * np.eye(3))


def test_interpolation_fraction_outside_unit_interval():
    for alpha in (-0.1, 1.1, np.nan):
        with pytest.raises(InvalidArgumentError):
            core.se3_interpolate(I4, I4, alpha)


def test_extrinsic_must_be_a_pose():
    with pytest.raises(NotRotationError):
        CameraExtrinsic.from_matrix(with_value(I4, (1, 1), 3.0))


@settings(max_examples=500, deadline=None)
@given(hnp.arrays(np.float64, st.sampled_from([(4, 4), (39, 4, 4), (2, 4, 4)]),
                  elements=st.floats(allow_nan=True, allow_infinity=True, width=64)))
def test_random_arrays_never_crash(array):
    """Arbitrary float arrays (NaN, Inf, huge, tiny) give a typed error or a valid result."""
    batch = array.reshape(-1, 4, 4)
    for call in (
        lambda: core.se3_check(array),
        lambda: core.se3_inverse(batch[0]),
        lambda: core.se3_compose(batch[0], batch[-1]),
        lambda: core.lift_proposal_arrays(batch[0], batch[-1], batch),
    ):
        try:
            result = call()
        except CoreError:
            continue
        for out in result if isinstance(result, tuple) else (result,):
            if out is not None:
                assert np.all(np.isfinite(out))


def test_translation_beyond_the_stated_bound_is_rejected():
    far = with_value(I4, (1, 3), core.MAX_TRANSLATION_M)
    core.se3_check(far)
    with pytest.raises(InvalidArgumentError, match="exceeds"):
        core.se3_check(with_value(I4, (1, 3), 1.5 * core.MAX_TRANSLATION_M))


@pytest.mark.parametrize("bad", [np.eye(4, dtype=complex), np.eye(4, dtype=bool), np.full((4, 4), "1"), np.full((4, 4), None)])
def test_non_real_arrays_are_rejected_not_cast(bad):
    with pytest.raises(InvalidArgumentError, match="expected real numbers"):
        core.se3_inverse(bad)


def test_integer_lists_and_strided_views_are_converted():
    np.testing.assert_array_equal(core.se3_inverse(np.eye(4, dtype=int).tolist()), np.eye(4))
    strided = np.zeros((4, 8))
    strided[:, ::2] = np.eye(4)
    np.testing.assert_array_equal(core.se3_inverse(strided[:, ::2]), np.eye(4))
    big_endian = np.eye(4).astype(">f8")
    np.testing.assert_array_equal(core.se3_compose(big_endian, big_endian), np.eye(4))


def test_lifter_bad_inputs():
    with pytest.raises(NotRotationError, match="B_T_C"):
        core.ProposalLifter(np.diag([-1.0, 1, 1, 1]))
    with pytest.raises(InvalidSizeError):
        core.ProposalLifter(np.eye(3))
    lifter = core.ProposalLifter(I4)
    good = proposal_array()
    with pytest.raises(NonFiniteError, match=r"k = 5"):
        lifter.lift(I4, with_value(good, (5, 0, 3), np.nan))
    with pytest.raises(InvalidSizeError):
        lifter.lift(I4, np.zeros((0, 4, 4)))
    with pytest.raises(InvalidSizeError):
        lifter.lift(np.eye(3), good)
    with pytest.raises(InvalidArgumentError, match="identity"):
        lifter.lift(I4, with_value(good, (0, 1, 3), 0.5))
    np.testing.assert_array_equal(lifter.lift(I4, good)[1], good)  # still usable after errors


def test_a_sample_beyond_float64_is_a_typed_error_and_nothing_is_returned():
    """Finite coefficients whose value overflows (1.7e308 + 1.7e308): ResultOverflowError, never an
    Inf sample (found by the C ABI fuzz targets)."""
    from diffwam_exec.core import Reference
    from diffwam_exec.errors import ResultOverflowError

    coefficients = np.zeros((1, 4, 8))
    coefficients[0, 0, :2] = 1.7e308
    reference = Reference.from_polynomials([0.0, 1.0], coefficients)
    assert np.isfinite(reference.evaluate(0.0)).all()
    with pytest.raises(ResultOverflowError, match="overflows float64"):
        reference.evaluate(1.0)
    with pytest.raises(ResultOverflowError):
        reference.evaluate_many([0.0, 1.0])


def test_the_shared_checks_refuse_what_each_caller_refused():
    """One home for the small validators (checks.py): bools, strings, NaN, negatives and
    out-of-range values are refused with the error type the callers documented."""
    from diffwam_exec import checks
    from diffwam_exec.errors import InvalidArgumentError, InvalidSizeError, NonFiniteError

    assert checks.finite("x", np.float32(1.5)) == 1.5 and checks.count("n", np.int64(3), 1) == 3
    for bad, error in ((True, InvalidArgumentError), ("1.0", InvalidArgumentError), (np.nan, NonFiniteError),
                       (np.inf, NonFiniteError)):
        with pytest.raises(error, match="x"):
            checks.finite("x", bad)
    with pytest.raises(InvalidArgumentError, match=">= 0"):
        checks.non_negative("x", -1e-9)
    with pytest.raises(InvalidArgumentError, match="> 0"):
        checks.positive("x", 0.0)
    with pytest.raises(InvalidArgumentError, match=r"\[0, 1\]"):
        checks.probability("p", 1.5)
    with pytest.raises(InvalidArgumentError, match=r"in \[1, 4\]"):
        checks.count("n", 5, 1, 4)
    with pytest.raises(InvalidArgumentError):
        checks.count("n", True, 0)
    vector = checks.real_vector("v", [1, 2, 3])
    assert vector.dtype == np.float64 and not vector.flags.writeable
    with pytest.raises(InvalidSizeError):
        checks.real_vector("v", [1.0, 2.0])
    with pytest.raises(NonFiniteError):
        checks.real_vector("v", [1.0, np.nan, 0.0])
    assert checks.real_scalar("s", np.array(2.0)) == 2.0
    with pytest.raises(InvalidArgumentError):
        checks.real_scalar("s", [1.0])
