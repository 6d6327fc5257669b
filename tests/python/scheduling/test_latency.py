"""Latency model and admission test (sec:direct, sec:rewrite): expectations are computed here by
hand or with numpy from the raw samples, not with the module's own helpers.

Unless a test says otherwise a request takes: input 0.01, rewrite 0.10, conditioning 0.05,
backbone 0.60, feature transfer 0.02 (prediction branch 0.77 s), geometry 0.30, geometry transfer
0.01 (geometry branch 0.31 s), head 0.04, output 0.01, planner 0.05, validation 0.02,
communication 0.03 (serial 0.16 s): critical path 0.93 s, stage sum 1.24 s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from diffwam_exec.scheduling import latency
from diffwam_exec.errors import InvalidArgumentError, NonFiniteError
from diffwam_exec.scheduling.latency import BACKBONE, STAGES, LatencyEstimate, LatencyModel, admit, critical_path_s, flight_time_budget_s, uncovered_time_s

BASE = {
    "input": 0.01, "rewrite": 0.10, "conditioning": 0.05, "backbone": 0.60, "feature_transfer": 0.02,
    "geometry": 0.30, "geometry_transfer": 0.01, "head": 0.04, "output": 0.01,
    "planner": 0.05, "validation": 0.02, "communication": 0.03,
}
SERIAL = 0.01 + 0.04 + 0.01 + 0.05 + 0.02 + 0.03


def request(**overrides: float) -> dict[str, float]:
    timings = dict(BASE)
    timings.update(overrides)
    return timings


def hand_critical_path(t: dict[str, float]) -> float:
    pred = t["rewrite"] + t["conditioning"] + t["backbone"] + t["feature_transfer"]
    geo = t["geometry"] + t["geometry_transfer"]
    return t["input"] + max(pred, geo) + t["head"] + t["output"] + t["planner"] + t["validation"] + t["communication"]


# --- critical path -------------------------------------------------------------------------------

def test_stage_names_cover_the_paper_terms():
    assert set(latency.STAGES) == set(BASE)
    assert len(latency.STAGES) == len(set(latency.STAGES)) == 12


def test_critical_path_prediction_branch_longer():
    # 0.77 s prediction beats 0.31 s geometry: geometry is hidden entirely.
    assert critical_path_s(BASE) == pytest.approx(0.01 + 0.77 + 0.04 + 0.01 + 0.05 + 0.02 + 0.03, abs=1e-12)
    assert critical_path_s(BASE) == pytest.approx(0.93, abs=1e-12)
    assert critical_path_s(BASE) < sum(BASE.values()) - 0.3  # not the 1.24 s sum


def test_critical_path_geometry_branch_longer():
    # Geometry 1.2 + 0.1 = 1.3 s against the 0.77 s prediction branch.
    t = request(geometry=1.2, geometry_transfer=0.1)
    assert critical_path_s(t) == pytest.approx(SERIAL + 1.3, abs=1e-12)
    # Shortening the prediction branch changes nothing while geometry dominates ...
    assert critical_path_s(request(geometry=1.2, geometry_transfer=0.1, backbone=0.1)) == pytest.approx(SERIAL + 1.3, abs=1e-12)
    # ... and lengthening geometry by 0.2 s costs exactly 0.2 s.
    assert critical_path_s(request(geometry=1.4, geometry_transfer=0.1)) == pytest.approx(SERIAL + 1.5, abs=1e-12)


def test_rewrite_is_on_the_prediction_branch_not_serial():
    # Rewriting 0.4 s longer with geometry 0.5 s slack ahead: hidden up to the slack only.
    t = request(geometry=1.2, geometry_transfer=0.1, rewrite=0.5)  # pred 1.17 < geo 1.3
    assert critical_path_s(t) == pytest.approx(SERIAL + 1.3, abs=1e-12)
    t = request(geometry=1.2, geometry_transfer=0.1, rewrite=0.7)  # pred 1.37 > geo 1.3
    assert critical_path_s(t) == pytest.approx(SERIAL + 1.37, abs=1e-12)


def test_critical_path_equal_branches_and_zeros():
    assert critical_path_s({name: 0.0 for name in BASE}) == 0.0
    t = request(geometry=0.77 - 0.01)  # geo = 0.77 = pred
    assert critical_path_s(t) == pytest.approx(0.93, abs=1e-12)


@pytest.mark.parametrize("bad, error", [
    ({"unknown_stage": 0.1}, InvalidArgumentError),
    ({"backbone": -0.01}, InvalidArgumentError),
    ({"backbone": float("nan")}, NonFiniteError),
    ({"planner": float("inf")}, NonFiniteError),
    ({"head": "0.04"}, InvalidArgumentError),
    ({"head": None}, InvalidArgumentError),
    ({"head": True}, InvalidArgumentError),
])
def test_critical_path_rejects_bad_timings(bad, error):
    with pytest.raises(error):
        critical_path_s(request(**bad))


@pytest.mark.parametrize("stage", sorted(BASE))
def test_critical_path_rejects_a_missing_stage(stage):
    t = dict(BASE)
    del t[stage]
    with pytest.raises(InvalidArgumentError, match=stage):
        critical_path_s(t)


def test_critical_path_rejects_non_mapping_and_accepts_numpy_scalars():
    with pytest.raises(InvalidArgumentError):
        critical_path_s([("input", 0.1)])
    t = {name: np.float32(v) for name, v in BASE.items()}
    assert critical_path_s(t) == pytest.approx(0.93, abs=1e-6)


# --- window estimate -----------------------------------------------------------------------------

def random_trace(rng: np.random.Generator, n: int) -> list[dict[str, float]]:
    trace = []
    for _ in range(n):
        t = {name: float(rng.uniform(0.5, 1.5) * v) for name, v in BASE.items()}
        if rng.random() < 0.3:  # geometry sometimes dominates
            t["geometry"] = float(rng.uniform(0.7, 1.2))
        trace.append(t)
    return trace


def test_estimate_is_numpy_quantile_of_critical_paths():
    rng = np.random.default_rng(7)
    trace = random_trace(rng, 40)
    model = LatencyModel(window=64, estimate_quantile=0.5, margin_floor_s=0.0, miss_rate=None)
    for t in trace:
        model.record(t)
    paths = np.array([hand_critical_path(t) for t in trace])
    est = model.estimate()
    assert not est.from_prior and est.samples == 40 == len(model)
    assert est.L_hat_s == pytest.approx(np.quantile(paths, 0.5), abs=1e-12)
    assert est.p50_s == pytest.approx(np.quantile(paths, 0.5), abs=1e-12)
    assert est.p95_s == pytest.approx(np.quantile(paths, 0.95), abs=1e-12)
    assert est.margin_s == pytest.approx(np.quantile(paths, 0.95) - np.quantile(paths, 0.5), abs=1e-12)
    for name in BASE:
        values = np.array([t[name] for t in trace])
        assert est.stage_quantiles_s[name] == pytest.approx((np.quantile(values, 0.5), np.quantile(values, 0.95)), abs=1e-12)


def test_estimate_quantile_and_floor_are_configurable():
    rng = np.random.default_rng(11)
    trace = random_trace(rng, 30)
    paths = np.array([hand_critical_path(t) for t in trace])
    model = LatencyModel(window=30, estimate_quantile=0.8, margin_quantile=0.99, margin_floor_s=0.05, miss_rate=None)
    for t in trace:
        model.record(t)
    est = model.estimate()
    assert est.L_hat_s == pytest.approx(np.quantile(paths, 0.8), abs=1e-12)
    assert est.margin_s == pytest.approx(np.quantile(paths, 0.99) - np.quantile(paths, 0.8) + 0.05, abs=1e-12)
    # At the margin quantile itself only the floor is left.
    top = LatencyModel(window=30, estimate_quantile=0.95, margin_quantile=0.95, margin_floor_s=0.05, miss_rate=None)
    for t in trace:
        top.record(t)
    assert top.estimate().margin_s == pytest.approx(0.05, abs=1e-15)


def test_overlapping_branches_median_differs_from_summed_quantiles():
    # The branches take turns being slow: 0.9 s against 0.1 s. Every request's path is
    # SERIAL + 0.9, yet each branch's median over the window is only 0.5 s.
    trace = []
    for i in range(20):
        slow_pred = i % 2 == 0
        trace.append(request(rewrite=0.0, conditioning=0.0, feature_transfer=0.0, geometry_transfer=0.0,
                             backbone=0.9 if slow_pred else 0.1, geometry=0.1 if slow_pred else 0.9))
    model = LatencyModel(window=20, min_samples=20, margin_floor_s=0.0)
    for t in trace:
        model.record(t)
    est = model.estimate()
    assert est.L_hat_s == pytest.approx(SERIAL + 0.9, abs=1e-12)
    assert est.margin_s == pytest.approx(0.0, abs=1e-12)
    summed_medians = sum(float(np.median([t[name] for t in trace])) for name in BASE)
    assert summed_medians == pytest.approx(SERIAL + 0.5 + 0.5, abs=1e-12)
    branchwise_medians = SERIAL + max(float(np.median([t["backbone"] for t in trace])),
                                      float(np.median([t["geometry"] for t in trace])))
    assert branchwise_medians == pytest.approx(SERIAL + 0.5, abs=1e-12)
    assert abs(est.L_hat_s - summed_medians) > 0.05 and abs(est.L_hat_s - branchwise_medians) > 0.3


def test_p95_differs_from_summed_stage_p95_when_spikes_do_not_coincide():
    # In 20 requests, planner, validation and communication each spike by +0.5 s in a different
    # two requests. Each stage's P95 sees its spike; no request has more than one.
    trace = []
    for i in range(20):
        spikes = {}
        if i in (0, 1):
            spikes["planner"] = BASE["planner"] + 0.5
        if i in (2, 3):
            spikes["validation"] = BASE["validation"] + 0.5
        if i in (4, 5):
            spikes["communication"] = BASE["communication"] + 0.5
        trace.append(request(**spikes))
    model = LatencyModel(window=20, estimate_quantile=0.95, margin_floor_s=0.0)
    for t in trace:
        model.record(t)
    est = model.estimate()
    paths = np.array([hand_critical_path(t) for t in trace])  # 14 x 0.93, 6 x 1.43
    assert est.L_hat_s == pytest.approx(np.quantile(paths, 0.95), abs=1e-12)
    assert est.L_hat_s == pytest.approx(1.43, abs=1e-12)
    stage_p95 = {name: float(np.quantile([t[name] for t in trace], 0.95)) for name in BASE}
    # P95 of 20 sits at sorted position 0.95 * 19 = 18.05, between the two spikes: the spike itself.
    assert stage_p95["planner"] == pytest.approx(BASE["planner"] + 0.5, abs=1e-12)
    summed_p95 = SERIAL + 0.77 + 3 * 0.5  # the branch stages do not vary
    assert sum(stage_p95[n] for n in latency.SERIAL_STAGES) + 0.77 == pytest.approx(summed_p95, abs=1e-12)
    assert summed_p95 - est.L_hat_s == pytest.approx(1.0, abs=1e-12)


def test_window_slides_out_an_early_slow_phase():
    window = 16
    model = LatencyModel(window=window, min_samples=4, margin_floor_s=0.0)
    slow = request(backbone=1.6)  # path 1.93 s
    fast = request()              # path 0.93 s
    for _ in range(window):
        model.record(slow)
    assert model.estimate().L_hat_s == pytest.approx(1.93, abs=1e-12)
    history = [1.93] * window
    for k in range(1, window + 1):
        model.record(fast)
        history.append(0.93)
        recent = np.array(history[-window:])
        est = model.estimate()
        assert len(model) == window and est.samples == window
        assert est.L_hat_s == pytest.approx(np.quantile(recent, 0.5), abs=1e-12)
        assert est.p95_s == pytest.approx(np.quantile(recent, 0.95), abs=1e-12)
        if k < window:
            # While one slow sample is left, P95 interpolates towards it (15 * 0.95 = 14.25: 1.18 s).
            assert est.p95_s >= 0.93 + 0.25 - 1e-12
    est = model.estimate()
    assert est.L_hat_s == pytest.approx(0.93, abs=1e-12)
    assert est.p95_s == pytest.approx(0.93, abs=1e-12)
    assert est.margin_s == pytest.approx(0.0, abs=1e-12)
    assert est.stage_quantiles_s["backbone"] == pytest.approx((0.60, 0.60), abs=1e-12)


def test_prior_used_until_min_samples():
    model = LatencyModel(window=64, min_samples=5)
    for _ in range(4):
        model.record(request(backbone=2.0))
        est = model.estimate()
        assert est.from_prior
        assert (est.L_hat_s, est.p50_s, est.p95_s) == (1.080, 1.080, 1.101)
    model.record(request(backbone=2.0))
    est = model.estimate()
    assert not est.from_prior and est.samples == 5
    assert est.L_hat_s == pytest.approx(0.01 + 2.17 + 0.15, abs=1e-12)


def test_default_prior_is_thor_flash_and_default_min_samples():
    assert LatencyModel().min_samples == 3 and LatencyModel().miss_rate == 0.05  # the conformal margin's
    model = LatencyModel(miss_rate=None)
    assert model.window == 64 and model.min_samples == 20
    est = model.estimate()
    assert est.from_prior and est.samples == 45
    assert est.L_hat_s == 1.080 and est.p95_s == 1.101
    assert est.margin_s == pytest.approx(1.101 - 1.080 + 0.010, abs=1e-12)
    assert dict(est.stage_quantiles_s) == {}
    for _ in range(19):
        model.record(BASE)
    assert model.estimate().from_prior
    model.record(BASE)
    assert not model.estimate().from_prior
    # min_samples defaults to the window when the window is shorter than 20.
    assert LatencyModel(window=8, miss_rate=None).min_samples == 8 and LatencyModel(window=2).min_samples == 2


def test_custom_prior_is_returned_marked_as_prior():
    prior = LatencyEstimate(L_hat_s=2.0, margin_s=0.3, p50_s=2.0, p95_s=2.3, samples=10)
    model = LatencyModel(window=10, prior=prior, min_samples=3)
    est = model.estimate()
    assert est.from_prior and (est.L_hat_s, est.margin_s, est.samples) == (2.0, 0.3, 10)


def test_record_rejects_bad_timings_and_keeps_window():
    model = LatencyModel(window=4, min_samples=1)
    model.record(BASE)
    for bad in (request(head=float("nan")), request(head=-1.0), {**BASE, "decode": 0.1}):
        with pytest.raises((InvalidArgumentError, NonFiniteError)):
            model.record(bad)
    missing = dict(BASE)
    del missing["validation"]
    with pytest.raises(InvalidArgumentError, match="validation"):
        model.record(missing)
    with pytest.raises(NonFiniteError):
        model.record(request(geometry=float("-inf")))
    assert len(model) == 1
    assert model.estimate().L_hat_s == pytest.approx(0.93, abs=1e-12)


@pytest.mark.parametrize("kwargs", [
    {"window": 0}, {"window": 2.5}, {"window": True},
    {"estimate_quantile": 1.5}, {"estimate_quantile": -0.1}, {"margin_quantile": float("nan")},
    {"estimate_quantile": 0.9, "margin_quantile": 0.5},
    {"margin_floor_s": -0.01},
    {"window": 8, "min_samples": 9}, {"min_samples": 0},
    {"prior": (1.0, 0.1)},
])
def test_model_rejects_bad_configuration(kwargs):
    with pytest.raises((InvalidArgumentError, NonFiniteError)):
        LatencyModel(**kwargs)


def test_model_rejects_non_finite_floor():
    with pytest.raises(NonFiniteError):
        LatencyModel(margin_floor_s=float("inf"))


@pytest.mark.parametrize("kwargs, error", [
    ({"L_hat_s": -1.0}, InvalidArgumentError),
    ({"margin_s": float("nan")}, NonFiniteError),
    ({"p50_s": 2.0, "p95_s": 1.0}, InvalidArgumentError),
    ({"samples": -1}, InvalidArgumentError),
    ({"stage_quantiles_s": {"decode": (0.1, 0.2)}}, InvalidArgumentError),
    ({"stage_quantiles_s": {"head": 0.1}}, InvalidArgumentError),
])
def test_estimate_rejects_bad_fields(kwargs, error):
    fields = {"L_hat_s": 1.0, "margin_s": 0.1, "p50_s": 1.0, "p95_s": 1.1, **kwargs}
    with pytest.raises(error):
        LatencyEstimate(**fields)


def test_estimate_is_read_only():
    est = LatencyModel(window=1).estimate()
    with pytest.raises(AttributeError):
        est.L_hat_s = 0.0
    model = LatencyModel(window=1)
    model.record(BASE)
    with pytest.raises(TypeError):
        model.estimate().stage_quantiles_s["head"] = (0.0, 0.0)


timing_values = st.floats(min_value=0.0, max_value=5.0, allow_nan=False, allow_infinity=False)
traces = st.lists(st.fixed_dictionaries({name: timing_values for name in BASE}), min_size=1, max_size=24)


@settings(max_examples=60, deadline=None)
@given(trace=traces, q=st.floats(min_value=0.0, max_value=1.0), floor=st.floats(min_value=0.0, max_value=0.1))
def test_property_margin_non_negative_and_estimate_within_samples(trace, q, floor):
    model = LatencyModel(window=16, estimate_quantile=q, margin_quantile=max(q, 0.95), margin_floor_s=floor, min_samples=1)
    for t in trace:
        model.record(t)
    paths = np.array([hand_critical_path(t) for t in trace[-16:]])
    est = model.estimate()
    assert est.margin_s >= floor >= 0.0
    tol = 1e-9 * max(1.0, paths.max())
    assert paths.min() - tol <= est.L_hat_s <= paths.max() + tol
    assert paths.min() - tol <= est.p50_s <= est.p95_s <= paths.max() + tol
    assert est.L_hat_s + est.margin_s >= est.p95_s - tol  # with margin_quantile >= 0.95


# --- admission (eq:budget) -----------------------------------------------------------------------

def test_admit_exactly_equal_is_admitted():
    # L + M + R = 0.5 + 0.25 + 0.25 = 1.0 = B = 11 - 10: all exact in binary.
    ok, window = admit(0.5, 0.25, 0.25, 10.0, 11.0)
    assert ok and window == (10.75, 10.75)


def test_admit_just_above_and_below():
    e_short = math.nextafter(11.0, 0.0)  # B one ulp below 1.0
    assert admit(0.5, 0.25, 0.25, 10.0, e_short) == (False, None)
    e_long = math.nextafter(11.0, 20.0)
    ok, window = admit(0.5, 0.25, 0.25, 10.0, e_long)
    assert ok and window == (10.75, e_long - 0.25)
    assert admit(0.5, 0.25 + 1e-9, 0.25, 10.0, 11.0) == (False, None)
    assert admit(0.5, 0.25 - 1e-9, 0.25, 10.0, 11.0)[0]


def test_admit_window_endpoints():
    # B = 3.0, L + M + R = 1.08 + 0.03 + 0.6 = 1.71: 1.29 s of slack for t_h.
    ok, (earliest, latest) = admit(1.08, 0.03, 0.6, 100.0, 103.0)
    assert ok
    assert earliest == pytest.approx(101.11, abs=1e-12)
    assert latest == pytest.approx(102.4, abs=1e-12)
    assert latest - earliest == pytest.approx(3.0 - 1.71, abs=1e-12)
    # Zero reserve (committed plan already ends at rest): t_h may go up to the expiry itself.
    ok, (earliest, latest) = admit(1.08, 0.03, 0.0, 100.0, 103.0)
    assert ok and latest == 103.0
    # Negative clock values are ordinary times.
    assert admit(0.5, 0.0, 0.0, -3.0, -2.0) == (True, (-2.5, -2.0))


def test_admit_rejects_when_reserve_eats_the_budget():
    # Fits without the reserve, not with it: R is part of the condition, not an afterthought.
    assert admit(1.08, 0.03, 0.0, 0.0, 1.5)[0]
    assert admit(1.08, 0.03, 0.5, 0.0, 1.5) == (False, None)
    # No budget at all: only an instantaneous, margin-free, reserve-free request would fit.
    assert admit(0.0, 0.0, 0.0, 5.0, 5.0) == (True, (5.0, 5.0))
    assert admit(0.01, 0.0, 0.0, 5.0, 5.0) == (False, None)


@pytest.mark.parametrize("args, error", [
    ((float("nan"), 0.1, 0.1, 0.0, 2.0), NonFiniteError),
    ((1.0, float("inf"), 0.1, 0.0, 2.0), NonFiniteError),
    ((1.0, 0.1, 0.1, float("-inf"), 2.0), NonFiniteError),
    ((1.0, 0.1, 0.1, 0.0, float("nan")), NonFiniteError),
    ((-0.1, 0.1, 0.1, 0.0, 2.0), InvalidArgumentError),
    ((1.0, -0.1, 0.1, 0.0, 2.0), InvalidArgumentError),
    ((1.0, 0.1, -0.1, 0.0, 2.0), InvalidArgumentError),
    ((1.0, 0.1, 0.1, 2.0, 1.0), InvalidArgumentError),   # e < u
    ((1.0, 0.1, 0.1, "0", 2.0), InvalidArgumentError),
])
def test_admit_rejects_bad_inputs(args, error):
    with pytest.raises(error):
        admit(*args)


@settings(max_examples=100, deadline=None)
@given(l_hat=st.floats(0.0, 5.0), m=st.floats(0.0, 1.0), r=st.floats(0.0, 3.0),
       u=st.floats(-1e4, 1e4), b=st.floats(0.0, 10.0))
def test_property_admitted_window_is_inside_the_budget(l_hat, m, r, u, b):
    e = u + b
    ok, window = admit(l_hat, m, r, u, e)
    if ok:
        earliest, latest = window
        assert u <= earliest <= latest <= e
        assert l_hat + m + r <= e - u
    else:
        assert window is None
        assert l_hat + m + r > e - u or u + l_hat + m > e - r


def test_flight_time_budget():
    assert flight_time_budget_s(10.0, 12.5) == 2.5
    assert flight_time_budget_s(3.0, 3.0) == 0.0
    with pytest.raises(InvalidArgumentError):
        flight_time_budget_s(3.0, 2.0)
    with pytest.raises(NonFiniteError):
        flight_time_budget_s(float("nan"), 2.0)


# --- uncovered time (eq:uncovered_time) ----------------------------------------------------------

def test_uncovered_time():
    assert uncovered_time_s(1.0, 1.5) == 0.0
    assert uncovered_time_s(1.5, 1.5) == 0.0
    assert uncovered_time_s(2.0, 1.5) == 0.5
    assert uncovered_time_s(1.25, 0.0) == 1.25


@pytest.mark.parametrize("args, error", [
    ((float("nan"), 1.0), NonFiniteError),
    ((1.0, float("inf")), NonFiniteError),
    ((-0.1, 1.0), InvalidArgumentError),
    ((1.0, -0.1), InvalidArgumentError),
])
def test_uncovered_time_rejects_bad_inputs(args, error):
    with pytest.raises(error):
        uncovered_time_s(*args)


@pytest.mark.parametrize("epsilon", [0.01, 0.05, 0.10])
@pytest.mark.parametrize("trace", ["stationary", "heavy_tailed", "regime_change"])
def test_the_conformal_margin_misses_at_most_its_target_rate_plus_the_binomial_bound(trace, epsilon):
    from diffwam_exec.sim import latency_traces

    n = 2000
    latencies = {"stationary": lambda: latency_traces.lognormal(1.080, 1.101, n, seed=1),
                 "heavy_tailed": lambda: latency_traces.heavy_tailed(1.080, 1.101, n, seed=2),
                 "regime_change": lambda: latency_traces.regime_change(1.080, 1.6, n, seed=3)}[trace]()
    rate = latency_traces.miss_rate(latencies, LatencyModel(miss_rate=epsilon))
    bound = 1.96 * np.sqrt(epsilon * (1.0 - epsilon) / n)
    assert rate <= epsilon + bound
    assert rate >= epsilon - bound  # it spends its target: not a margin so wide that nothing is ever late


def test_a_miss_lowers_the_conformal_level_and_a_result_in_time_raises_it():
    model = LatencyModel(miss_rate=0.05, adaptation_rate=0.1)
    model.observe(True)
    assert model.alpha == pytest.approx(0.05 + 0.1 * (0.05 - 1.0))
    model.observe(False)
    assert model.alpha == pytest.approx(0.05 + 0.1 * (0.05 - 1.0) + 0.1 * 0.05)
    assert (model.observed, model.missed) == (2, 1)
    for bad in (0.0, 1.0, -0.1, float("nan")):
        with pytest.raises((InvalidArgumentError, NonFiniteError)):
            LatencyModel(miss_rate=bad)


def test_the_conformal_margin_is_the_residuals_quantile_at_the_adapted_level():
    model = LatencyModel(miss_rate=0.2, margin_floor_s=0.0, window=64)
    paths = [1.0 + 0.01 * i for i in range(40)]
    for path in paths:
        timings = dict.fromkeys(STAGES, 0.0)
        timings[BACKBONE] = path
        model.record(timings)
    estimate = model.estimate()
    assert estimate.L_hat_s == pytest.approx(float(np.median(paths)))
    # Under 10 / 0.2 = 50 residuals recorded: the window's own, against the L̂ now.
    residuals = np.array(paths) - estimate.L_hat_s
    level = (1.0 - 0.2) * (1.0 + 1.0 / 40)
    assert estimate.margin_s == pytest.approx(float(np.quantile(residuals, level)))
    assert estimate.alpha == pytest.approx(0.2)
