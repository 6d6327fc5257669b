"""6D convention, Gram-Schmidt and the squared geodesic against numpy/scipy references."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from diffwam_exec.errors import InvalidSizeError
from diffwam_exec.posehead.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix, squared_geodesic
from diffwam_exec.so3_numpy import geodesic_angle


def numpy_gram_schmidt(a: np.ndarray) -> np.ndarray:
    a1, a2 = a[:3], a[3:]
    b1 = a1 / np.linalg.norm(a1)
    b2 = a2 - b1.dot(a2) * b1
    b2 /= np.linalg.norm(b2)
    return np.column_stack((b1, b2, np.cross(b1, b2)))


def random_rotations(n: int, seed: int) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_matrix()


def test_6d_is_the_first_two_columns_hand_case() -> None:
    # 90 deg about z: x -> y, y -> -x. Columns: (0,1,0), (-1,0,0), (0,0,1).
    rz90 = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert matrix_to_rotation_6d(rz90).tolist() == [0.0, 1.0, 0.0, -1.0, 0.0, 0.0]


def test_round_trip_matrix_6d_matrix() -> None:
    rotations = torch.from_numpy(random_rotations(200, 1))
    back = rotation_6d_to_matrix(matrix_to_rotation_6d(rotations))
    assert torch.allclose(back, rotations, atol=1e-12)


def test_gram_schmidt_matches_numpy_and_is_a_rotation() -> None:
    raw = np.random.default_rng(2).normal(size=(100, 6))
    ours = rotation_6d_to_matrix(torch.from_numpy(raw)).numpy()
    for a, r in zip(raw, ours):
        np.testing.assert_allclose(r, numpy_gram_schmidt(a), atol=1e-12)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", ours, ours), np.broadcast_to(np.eye(3), ours.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(ours), 1.0, atol=1e-12)


def test_gram_schmidt_of_a_degenerate_input_is_finite() -> None:
    degenerate = torch.tensor([[0.0] * 6, [1.0, 0.0, 0.0, 2.0, 0.0, 0.0]])
    assert torch.isfinite(rotation_6d_to_matrix(degenerate)).all()


def test_gram_schmidt_gradcheck() -> None:
    raw = torch.randn(4, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rotation_6d_to_matrix, (raw,))


def test_squared_geodesic_matches_the_paper_arccos_formula() -> None:
    a = random_rotations(300, 3)
    # Angles spread over (0, pi): rotate a by known axis-angles.
    angles = np.linspace(1e-3, math.pi - 1e-6, 300)  # both formulas: up to pi/2 and beyond
    axes = np.random.default_rng(4).normal(size=(300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    b = a @ Rotation.from_rotvec(axes * angles[:, None]).as_matrix()
    reference = geodesic_angle(a, b) ** 2
    np.testing.assert_allclose(reference, angles**2, rtol=1e-6)
    ours = squared_geodesic(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    np.testing.assert_allclose(ours, angles**2, rtol=1e-9, atol=1e-12)


def test_squared_geodesic_small_angles_are_accurate_in_float32() -> None:
    angle = 1e-4  # (tr - 1)/2 rounds to exactly 1 in float32 here; the half-sine form does not.
    b = torch.from_numpy(Rotation.from_rotvec([0.0, angle, 0.0]).as_matrix()).float()
    value = squared_geodesic(torch.eye(3), b).item()
    assert value == pytest.approx(angle**2, rel=1e-2)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradient_finite_at_exactly_zero_error(dtype: torch.dtype) -> None:
    raw = torch.tensor([[0.3, -0.2, 0.9, 0.5, 0.8, 0.1]], dtype=dtype, requires_grad=True)
    target = rotation_6d_to_matrix(raw.detach())
    loss = squared_geodesic(rotation_6d_to_matrix(raw), target).sum()
    loss.backward()
    assert loss.item() == pytest.approx(0.0, abs=1e-6)
    assert torch.isfinite(raw.grad).all()
    assert raw.grad.abs().max().item() < 1e-3  # the minimum: (near) zero gradient


def rotation_about_z(angle: torch.Tensor) -> torch.Tensor:
    c, s_ = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    return torch.stack((torch.stack((c, -s_, zero)), torch.stack((s_, c, zero)), torch.stack((zero, zero, one))))


@pytest.mark.parametrize("dtype, rel", [(torch.float64, 1e-6), (torch.float32, 2e-2)])
def test_the_slope_along_a_geodesic_is_2_theta_up_to_pi(dtype: torch.dtype, rel: float) -> None:
    """d(theta^2)/dtheta = 2 theta: the analytic slope, also within 1e-4 of pi, where any function
    of |R1 - R2|_F alone has a slope falling to 0 (the former linear continuation had 0.31 at
    pi - 1e-4 against 2 pi)."""
    axis = torch.tensor([0.3, -0.5, 0.8], dtype=torch.float64)
    start = torch.from_numpy(Rotation.from_rotvec(axis.numpy() * 0.7).as_matrix()).to(dtype)
    gaps = [1.5, 1.0, 1e-1, 1e-2, 1e-3, 1e-4] + ([1e-5, 1e-6] if dtype == torch.float64 else [])
    for theta in [0.3, math.pi / 2, *(math.pi - gap for gap in gaps)]:
        angle = torch.tensor(theta, dtype=dtype, requires_grad=True)
        value = squared_geodesic(start, start @ rotation_about_z(angle))
        value.backward()
        assert value.item() == pytest.approx(theta**2, rel=rel * 1e-3 if dtype == torch.float64 else 1e-5), theta
        assert angle.grad.item() == pytest.approx(2.0 * theta, rel=rel), theta


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_at_exactly_pi_the_value_is_pi_squared_and_the_gradient_finite(dtype: torch.dtype) -> None:
    target = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=dtype))  # pi about z
    raw = torch.tensor([[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]], dtype=dtype, requires_grad=True)
    loss = squared_geodesic(rotation_6d_to_matrix(raw), target[None]).sum()
    loss.backward()
    assert loss.item() == pytest.approx(math.pi**2, rel=1e-6)
    assert torch.isfinite(raw.grad).all()  # the kink's subgradient (0), not a NaN


def test_gradient_matches_finite_differences_near_pi() -> None:
    near_pi = torch.from_numpy(Rotation.from_rotvec([[0.0, 0.0, math.pi - 0.01], [2.0, 1.0, -2.0]]).as_matrix())
    raw = torch.tensor([[1.0, 0.0, 0.0, 0.0, 1.0, 0.0], [0.2, 0.9, -0.1, -0.8, 0.3, 0.4]], dtype=torch.float64,
                       requires_grad=True)
    assert torch.autograd.gradcheck(lambda r: squared_geodesic(rotation_6d_to_matrix(r), near_pi), (raw,))


def test_gradient_matches_finite_differences_mid_range() -> None:
    target = torch.from_numpy(random_rotations(3, 5))
    raw = torch.randn(3, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r: squared_geodesic(rotation_6d_to_matrix(r), target), (raw,))


def test_bad_shapes_name_the_expected_shape() -> None:
    with pytest.raises(InvalidSizeError, match=r"\(\.\.\., 6\)"):
        rotation_6d_to_matrix(torch.zeros(4, 5))
    with pytest.raises(InvalidSizeError, match=r"\(\.\.\., 3, 3\)"):
        squared_geodesic(torch.zeros(2, 3, 4), torch.zeros(2, 3, 4))
    with pytest.raises(InvalidSizeError, match="rotation_b"):
        squared_geodesic(torch.eye(3).expand(2, 3, 3), torch.eye(3))
