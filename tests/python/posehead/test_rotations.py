"""6D convention, Gram-Schmidt and the squared geodesic against numpy/scipy references."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from diffwam_exec.errors import InvalidSizeError
from diffwam_exec.posehead.rotations import matrix_to_rotation_6d, rotation_6d_to_matrix, squared_geodesic
from diffwam_exec.posehead.so3_numpy import geodesic_angle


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
    angles = np.linspace(1e-3, math.pi - 3e-3, 300)  # below the linear band near pi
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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradient_finite_and_nonzero_near_pi(dtype: torch.dtype) -> None:
    angle = math.pi - 1e-7
    target = torch.from_numpy(Rotation.from_rotvec([0.0, 0.0, angle]).as_matrix()).to(dtype)
    raw = torch.tensor([[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]], dtype=dtype, requires_grad=True)
    loss = squared_geodesic(rotation_6d_to_matrix(raw), target[None]).sum()
    loss.backward()
    # Linear continuation inside the band theta > pi - 2 sqrt(margin): a slight underestimate.
    band_start = (math.pi - 2e-3) ** 2
    assert band_start <= loss.item() <= angle**2
    assert loss.item() == pytest.approx(angle**2, rel=1e-3)
    assert torch.isfinite(raw.grad).all()
    assert raw.grad.abs().max().item() > 0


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
