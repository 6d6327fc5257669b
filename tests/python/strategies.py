"""Hypothesis strategies for rotations, poses and proposals."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from reference import make_pose, rodrigues

coordinate = st.floats(-100.0, 100.0, allow_nan=False, allow_infinity=False)
unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def rotations(draw, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    axis = np.array([draw(unit), draw(unit), draw(unit)])
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    angle = draw(st.floats(0.0, max_angle))
    return rodrigues(axis / np.linalg.norm(axis) * angle)


@st.composite
def poses(draw, max_angle: float = np.pi - 1e-3) -> np.ndarray:
    return make_pose(draw(rotations(max_angle)), np.array([draw(coordinate) for _ in range(3)]))


@st.composite
def proposals(draw, n: int = 39) -> np.ndarray:
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    out = np.empty((n, 4, 4))
    out[0] = np.eye(4)
    for k in range(1, n):
        axis_angle = rng.normal(size=3) * 0.5
        out[k] = make_pose(rodrigues(axis_angle), rng.uniform(-30, 30, size=3))
    return out
