"""The fuzz targets' inputs: random bytes read as float64 arrays; valid poses, times and
references with one thing broken (NaN, Inf, huge, subnormal, a non-orthonormal or reflected
rotation, a damaged bottom row, a translation beyond DWM_MAX_TRANSLATION_M, times not increasing,
a time outside a span); NULL for any pointer (``null_or``); counts that are zero, small (with
buffers of exactly that many values, so that AddressSanitizer sees any access past them) or
beyond a documented limit (with a one-element buffer: the call must refuse before touching it)."""

from __future__ import annotations

import math
from ctypes import c_double

import numpy as np
from hypothesis import given, strategies as st

from fuzz_contract import (
    HUGE_COUNTS,
    MAX_TRANSLATION,
    OK,
    addr,
    adopt,
    call,
    handle_out,
    Handles,
    QpSettings,
    span_of,
    TrackingModel,
    TransitionSettings,
)

seeds = st.integers(0, 2**32 - 1)
SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-6, 1e-12, 1e-300, 5e-324, -5e-324, 1e7, -1e7, np.nextafter(1e7, np.inf),
           1e8, 1e100, 1e300, 1.7976931348623157e308, -1.7976931348623157e308, math.inf, -math.inf, math.nan,
           -math.nan, np.frombuffer(bytes.fromhex("0100000000f07f7f")[::-1], np.float64)[0].item()]
specials = st.sampled_from(SPECIAL)
any_double = st.one_of(specials, st.floats(), st.floats(-10.0, 10.0))


def null_or(draw, value):
    """``value``, or NULL one time in 16 (or never, with nulls.allowed off for this example)."""
    return None if nulls.allowed and draw(st.integers(0, 15)) == 0 else value


class nulls:
    """Whether null_or may give NULL: off for one example in four (so that calls with many pointer
    arguments also get all of them), drawn at the start of each example by the given_ wrapper."""

    allowed = True


def given_(**strategies):
    """hypothesis.given, with nulls.allowed drawn first for each example."""
    def decorate(test):
        @given(_nulls_allowed=st.integers(0, 3).map(bool), **strategies)
        def wrapper(_nulls_allowed, **kwargs):
            nulls.allowed = _nulls_allowed
            try:
                test(**kwargs)
            finally:
                nulls.allowed = True
        wrapper.__name__ = test.__name__
        wrapper.__doc__ = test.__doc__
        wrapper.__module__ = test.__module__
        return wrapper
    return decorate


def uniform(n: int, low: float, high: float):
    """n values uniform in [low, high] (no special ones)."""
    return seeds.map(lambda seed: np.random.default_rng(seed).uniform(low, high, n))


def raw(n: int):
    """n float64 values from random bytes (any bit pattern: NaNs, subnormals, huge)."""
    return st.binary(min_size=8 * n, max_size=8 * n).map(lambda b: np.frombuffer(b, np.float64).copy())


@st.composite
def doubles(draw, n: int, low: float = -10.0, high: float = 10.0):
    """n values: moderate, then maybe a few special ones, or random bytes."""
    mode = draw(st.sampled_from(["moderate", "moderate", "special", "bytes"]))
    if mode == "bytes":
        return draw(raw(n))
    values = np.random.default_rng(draw(seeds)).uniform(low, high, n)
    if mode == "special" and n:
        for _ in range(draw(st.integers(1, 3))):
            values[draw(st.integers(0, n - 1))] = draw(any_double)
    return values


def random_rotations(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


POSE_DAMAGE = ["value", "scale", "shear", "reflect", "bottom", "translation", "zero", "transpose"]


def damage_pose(T: np.ndarray, how: str, rng, value: float) -> None:
    """Breaks one (4, 4) pose in place, one way a caller might."""
    i, j = int(rng.integers(3)), int(rng.integers(3))
    small = float(rng.choice([3e-7, 1.5e-6, 1e-4, 0.3]))  # around the tolerance and far beyond
    if how == "value":
        T[int(rng.integers(4)), int(rng.integers(4))] = value
    elif how == "scale":
        T[:3, :3] *= 1.0 + small
    elif how == "shear":
        T[i, j] += small
    elif how == "reflect":
        T[:3, j] *= -1.0
    elif how == "bottom":
        T[3, int(rng.integers(4))] += small
    elif how == "translation":
        beyond = [np.nextafter(MAX_TRANSLATION, np.inf), 1.5e7, 1e300]
        T[i, 3] = float(rng.choice([1.0, -1.0])) * float(rng.choice(beyond))
    elif how == "zero":
        T[:] = 0.0
    else:
        T[:] = T.T.copy()


@st.composite
def pose_arrays(draw, n: int, first_identity: bool = False, valid: bool = False):
    """n poses, (n*16,) row-major: valid ones, valid ones with some broken, or random bytes."""
    mode = "valid" if valid else draw(st.sampled_from(["valid", "valid", "broken", "broken", "bytes"]))
    if mode == "bytes":
        return draw(raw(16 * n))
    rng = np.random.default_rng(draw(seeds))
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = random_rotations(rng, n)
    scale = draw(st.sampled_from([0.0, 1.0, 100.0, 1e4, 0.999 * MAX_TRANSLATION]))
    T[:, :3, 3] = rng.uniform(-scale, scale, (n, 3))
    T[:, 3, 3] = 1.0
    if first_identity and n and draw(st.integers(0, 7)):
        T[0] = np.eye(4)
    if mode == "broken" and n:
        for _ in range(draw(st.integers(1, 2))):
            damage_pose(T[draw(st.integers(0, n - 1))], draw(st.sampled_from(POSE_DAMAGE)), rng, draw(any_double))
    return T.reshape(-1).copy()


TIME_DAMAGE = ["repeat", "back", "value", "swap"]


@st.composite
def time_arrays(draw, n: int, start=None, min_step: float = 1e-9):
    """n times: strictly increasing (steps log-uniform from min_step to 10 s), maybe broken, or bytes."""
    mode = draw(st.sampled_from(["valid", "valid", "valid", "broken", "bytes"]))
    if mode == "bytes":
        return draw(raw(n))
    rng = np.random.default_rng(draw(seeds))
    if start is None:
        start = draw(st.one_of(st.sampled_from([0.0, 1.0, -5.0, 1e6, 1.7e9]), st.floats(-1e4, 1e4)))
    steps = 10.0 ** rng.uniform(math.log10(min_step), 1.0, max(n - 1, 0))
    t = start + np.concatenate([[0.0], np.cumsum(steps)])[:n]
    if mode == "broken" and n:
        k = draw(st.integers(0, n - 1))
        how = draw(st.sampled_from(TIME_DAMAGE))
        if how == "repeat" and k:
            t[k] = t[k - 1]
        elif how == "back" and k:
            t[k] = t[k - 1] - steps[k - 1]
        elif how == "swap" and k:
            t[k - 1], t[k] = t[k], t[k - 1]
        else:
            t[k] = draw(any_double)
    return t


@st.composite
def reference_specs(draw, n: int | None = None, valid: bool = False):
    """(knots, coefficients) for dwm_reference_create, n segments (1 to 4 if not given); with
    valid=True always accepted."""
    if n is None:
        n = draw(st.integers(1, 4))
    if valid:
        rng = np.random.default_rng(draw(seeds))
        steps = rng.uniform(0.05, 3.0, n)
        knots = draw(st.sampled_from([0.0, 10.0, 1.7e9])) + np.concatenate([[0.0], np.cumsum(steps)])
        scale = np.array([3.0, 1.0, 0.3, 0.1, 0.03, 0.01, 0.003, 0.001])
        coefficients = rng.normal(size=(n, 4, 8)) * scale * draw(st.sampled_from([0.0, 0.1, 1.0, 10.0]))
        return knots, coefficients.reshape(-1)
    knots = draw(time_arrays(n + 1))
    mode = draw(st.sampled_from(["moderate", "moderate", "large", "special", "bytes"]))
    if mode == "bytes":
        return knots, draw(raw(32 * n))
    rng = np.random.default_rng(draw(seeds))
    magnitude = draw(st.sampled_from([1.0, 1e3, 1e100, 1e300])) if mode == "large" else 1.0
    coefficients = rng.normal(size=32 * n) * magnitude
    if mode == "special":
        coefficients[draw(st.integers(0, 32 * n - 1))] = draw(any_double)
    return knots, coefficients


def make_reference(handles: Handles, spec):
    """A reference handle from (knots, coefficients) through dwm_reference_create, or None."""
    knots, coefficients = spec
    handle = handle_out()
    status = call("dwm_reference_create", addr(knots), len(knots) - 1, addr(coefficients), addr(handle),
                  outputs=[handle])
    return handles.keep(adopt(status, handle, "dwm_reference_destroy"))


@st.composite
def times_around(draw, start: float, expiry: float):
    """A time inside [start, expiry], at or just past either end, far outside, or special."""
    kind = draw(st.sampled_from(["inside", "inside", "inside", "start", "expiry", "before", "after", "far", "any"]))
    if kind == "inside":
        return min(start + draw(st.floats(0.0, 1.0)) * (expiry - start), expiry)
    if kind == "any":
        return draw(any_double)
    return {
        "start": start,
        "expiry": expiry,
        "before": float(np.nextafter(start, -np.inf)),
        "after": float(np.nextafter(expiry, np.inf)),
        "far": expiry + 1e6,
    }[kind]


@st.composite
def slices(draw, start: float, expiry: float):
    """(from, to): mostly from < to inside the span."""
    a, b = draw(times_around(start, expiry)), draw(times_around(start, expiry))
    return (min(a, b), max(a, b)) if draw(st.integers(0, 3)) else (a, b)


def sizes(small_max: int):
    """A count: small (buffers that size), zero, or huge (beyond any documented limit)."""
    return st.one_of(st.integers(1, small_max), st.just(0), st.sampled_from(HUGE_COUNTS))


def buffer_count(n: int, limit: int) -> int:
    """How many items to allocate for a claimed count n: n itself when it could be accepted,
    one when n is beyond the documented limit (the call must refuse before reading)."""
    return n if n <= limit else 1


@st.composite
def references(draw, handles: Handles, valid_only: bool = False):
    """A reference handle (NULL one time in 16, never NULL with valid_only)."""
    spec = draw(reference_specs(valid=True)) if valid_only or draw(st.integers(0, 3)) else draw(reference_specs())
    reference = make_reference(handles, spec)
    if reference is None:
        reference = make_reference(handles, draw(reference_specs(valid=True)))
    return reference if valid_only else null_or(draw, reference)


def _reference_and_time(data, handles):
    """A valid reference, its span, the handle to pass (NULL one time in 16) and a time around it."""
    reference = data.draw(references(handles, valid_only=True))
    start, expiry = span_of(reference)
    return reference, start, expiry, null_or(data.draw, reference), data.draw(times_around(start, expiry))


@st.composite
def tracking_models(draw):
    """A model from dwm_tracking_model_second_order's domain, or random numbers."""
    model = TrackingModel()
    if draw(st.integers(0, 3)):
        parameters = [draw(uniform(3, 0.01, 10.0)) for _ in range(4)]
        status = call("dwm_tracking_model_second_order", *map(addr, parameters), addr(model), outputs=[model])
        if status == OK:
            return model
    model.error_dynamics[:] = draw(doubles(27, -20.0, 20.0)).tolist()
    model.jerk_noise_psd[:] = draw(doubles(3, 0.0, 10.0)).tolist()
    return model


@st.composite
def qp_problems(draw):
    """(n, P, q, m_eq, A_eq, b_eq, m_in, A_in, l_in, u_in), buffers exactly the sizes given."""
    huge = draw(st.integers(0, 9)) == 0
    if huge:  # one size beyond the limits: refused before any buffer is read
        n, m_eq, m_in = draw(st.sampled_from([(4097, 0, 0), (2**64 - 1, 0, 0), (2, 4097, 0), (2, 0, 65537),
                                               (2, 2**64 - 1, 2**64 - 1), (0, 1, 1)]))
        k_n, k_eq, k_in = (min(v, 2) for v in (n, m_eq, m_in))
    else:
        n, m_eq, m_in = draw(st.integers(1, 5)), draw(st.integers(0, 3)), draw(st.integers(0, 4))
        k_n, k_eq, k_in = n, m_eq, m_in
    rng = np.random.default_rng(draw(seeds))
    kind = draw(st.sampled_from(["convex", "convex", "convex", "indefinite", "random"]))
    if kind == "random":
        P = draw(doubles(k_n * k_n))
    else:
        M = rng.normal(size=(k_n, k_n))
        P = M @ M.T + (1e-3 * np.eye(k_n) if kind == "convex" else -np.eye(k_n))
        P = P.ravel().copy()
    q = draw(doubles(k_n))
    A_eq, b_eq = draw(doubles(k_eq * k_n)), draw(doubles(k_eq))
    A_in = draw(doubles(k_in * k_n))
    centre, width = rng.normal(size=k_in), rng.uniform(-0.5, 3.0, k_in)  # some l > u
    l_in, u_in = centre - width, centre + width
    for bound in (l_in, u_in):
        if k_in and draw(st.booleans()):
            bound[draw(st.integers(0, k_in - 1))] = draw(st.sampled_from([-math.inf, math.inf, math.nan, 1e300]))
    return n, P, q, m_eq, A_eq, b_eq, m_in, A_in, l_in, u_in


@st.composite
def transition_settings(draw):
    """Settings in their domain, or (one time in three) with one field outside it."""
    limit_sets = st.one_of(st.just([1.0, 1.0, 1.0, 1.0]), st.just([5.0, 5.0, 3.0, 2.0]), uniform(4, 0.01, 50.0))
    settings_ = TransitionSettings(
        (c_double * 4)(*draw(limit_sets)), (c_double * 4)(*draw(limit_sets)), (c_double * 4)(*draw(limit_sets)),
        draw(st.sampled_from([1.0, 1e-3, 1e3])),
        draw(st.sampled_from([2, 3, 5, 20, 20, 1000])),
        draw(st.sampled_from([0, 1, 1, -1])),  # any non-zero asks for acceleration continuity
        QpSettings(draw(st.sampled_from([500, 500, 3])), draw(st.sampled_from([1e-9, 1e-6]))),
    )
    if draw(st.integers(0, 2)) == 0:
        field = draw(st.sampled_from(["max_velocity", "max_acceleration", "max_jerk", "tracking_weight",
                                      "bound_samples", "max_iterations", "feasibility_tolerance"]))
        if field.startswith("max_") and field != "max_iterations":
            getattr(settings_, field)[draw(st.integers(0, 3))] = draw(st.one_of(specials, any_double))
        elif field == "tracking_weight":
            settings_.tracking_weight = draw(st.one_of(specials, any_double))
        elif field == "bound_samples":
            settings_.bound_samples = draw(st.sampled_from([-1, 0, 1, 1001, -(2**31), 2**31 - 1]))
        elif field == "max_iterations":
            settings_.qp.max_iterations = draw(st.sampled_from([0, -1, -(2**31), 1]))
        else:
            settings_.qp.feasibility_tolerance = draw(st.one_of(specials, any_double))
    return settings_


@st.composite
def transition_case(draw, handles: Handles):
    """committed, proposal, t_h, duration, settings: mostly ones whose times are in range."""
    committed = draw(references(handles))
    proposal = draw(references(handles))
    c_span = span_of(committed) if committed is not None else (0.0, 1.0)
    t_h = draw(times_around(*c_span))
    duration = draw(st.one_of(st.sampled_from([0.2, 1.0, 1e-70, 0.0, -1.0]), st.floats(0.01, 5.0), any_double))
    if proposal is not None and committed is not None and draw(st.integers(0, 3)) and math.isfinite(t_h):
        p_span = span_of(proposal)  # move the proposal so that t_h + duration is inside it
        moved = handle_out()
        offset = t_h + (duration if math.isfinite(duration) else 0.0) - 0.5 * (p_span[0] + p_span[1])
        status = call("dwm_reference_shift", proposal, offset, addr(moved), outputs=[moved])
        proposal = handles.keep(adopt(status, moved, "dwm_reference_destroy")) or proposal
    return committed, proposal, t_h, duration, null_or(draw, draw(transition_settings()))


@st.composite
def mavlink_id_values(draw):
    """Five ids in 0..255, one of them out of range one time in four."""
    ids = draw(st.lists(st.integers(0, 255), min_size=5, max_size=5))
    if draw(st.integers(0, 3)) == 0:
        ids[draw(st.integers(0, 4))] = draw(st.sampled_from([-1, 256, -(2**31), 2**31 - 1]))
    return ids
