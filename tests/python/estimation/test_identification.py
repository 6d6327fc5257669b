"""The tracking-model fit recovers the parameters of a simulated flight."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from diffwam_exec.estimation.identification import (
    delayed,
    error_dynamics,
    fit_delay,
    followed_span_s,
    identify,
    identify_flights,
    tracking_error_m,
    tracking_from_record,
)

ROOT = Path(__file__).resolve().parents[3]


def simulated_flight(omega, zeta, lag, seed=0, n=15000, dt=0.02, jerk_psd=0.5, noise=1e-3, delay_s=0.0):
    """Reference: a smooth wander; vehicle: the reference ``delay_s`` late (exactly: the sines
    evaluated at t - delay_s) + a tracking error driven by white jerk of PSD ``jerk_psd`` through
    the model (exact discretisation, Van Loan); measurements with a little noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    reference = np.zeros((n, 9))
    followed = np.zeros((n, 9))
    for axis in range(3):
        phase = rng.uniform(0, 2 * np.pi)
        for out, shift in ((reference, 0.0), (followed, delay_s)):
            out[:, axis] = 3 * np.sin(0.3 * (t - shift) + phase)
            out[:, 3 + axis] = 0.9 * np.cos(0.3 * (t - shift) + phase)
            out[:, 6 + axis] = -0.27 * np.sin(0.3 * (t - shift) + phase)
    error = np.zeros((n, 9))
    for axis in range(3):
        A = error_dynamics(omega[axis], zeta[axis], lag[axis])
        M = np.zeros((6, 6))
        M[:3, :3], M[2, 5], M[3:, 3:] = -A * dt, jerk_psd * dt, A.T * dt
        C = expm(M)
        F = C[3:, 3:].T
        Q = F @ C[:3, 3:]
        L = np.linalg.cholesky(0.5 * (Q + Q.T) + 1e-15 * np.eye(3))
        e = np.zeros(3)
        for k in range(n):
            error[k, [axis, 3 + axis, 6 + axis]] = e
            e = F @ e + L @ rng.normal(size=3)
    measured = followed + error + rng.normal(scale=noise, size=(n, 9))
    return t, reference, measured


def test_fit_recovers_omega_zeta_and_lag():
    omega, zeta, lag = (1.5, 2.5, 3.0), (0.7, 0.9, 1.1), (0.08, 0.15, 0.05)
    for seed in (0, 1):
        t, reference, measured = simulated_flight(omega, zeta, lag, seed=seed)
        fits = identify(t, reference, measured, horizon_s=0.1)
        for axis, fit in enumerate(fits):
            assert fit.omega_rad_s == pytest.approx(omega[axis], rel=0.05)
            assert fit.zeta == pytest.approx(zeta[axis], rel=0.15)
            assert fit.accel_lag_s == pytest.approx(lag[axis], rel=0.15)
            assert fit.residual_rms < 0.8  # predicts well inside the data's own spread


def test_fit_recovers_a_delay_and_the_loop_behind_it():
    """A vehicle following its setpoints 0.23 s late: the delay comes out within 5 ms and the loop
    as well as without one; fitted without the delay, the loop is wrong (what a real autopilot's
    flights gave before the delay was in the family)."""
    omega, zeta, lag = (1.5, 2.5, 3.0), (0.7, 0.9, 1.1), (0.08, 0.15, 0.05)
    t, reference, measured = simulated_flight(omega, zeta, lag, seed=2, delay_s=0.23)
    fits = identify(t, reference, measured)  # the horizons Phi is asked for, pooled
    for axis, fit in enumerate(fits):
        assert fit.delay_s == pytest.approx(0.23, abs=0.005)
        assert fit.omega_rad_s == pytest.approx(omega[axis], rel=0.05)
        assert fit.zeta == pytest.approx(zeta[axis], rel=0.15)
        assert fit.accel_lag_s == pytest.approx(lag[axis], rel=0.15)
    # Two flights, fitted together: the same answer, though their clocks do not join.
    halves = identify_flights([(t[:8000], reference[:8000], measured[:8000]),
                               (t[8000:] + 1e3, reference[8000:], measured[8000:])])
    for axis, fit in enumerate(halves):
        assert fit.delay_s == pytest.approx(0.23, abs=0.005)
        assert fit.omega_rad_s == pytest.approx(omega[axis], rel=0.05)
        # No pair spans the two: per horizon h, h / 20 ms pairs fewer, and the delay's 12 samples
        # at the second flight's start (43 + 48).
        assert fit.pairs == fits[axis].pairs - 91
    undelayed = identify(t, reference, measured, horizon_s=0.1, max_delay_s=0.0)
    assert all(fit.delay_s == 0.0 for fit in undelayed)
    assert any(abs(fit.omega_rad_s / omega[axis] - 1.0) > 0.2 for axis, fit in enumerate(undelayed))


def test_delay_fit_against_a_shifted_copy():
    t = np.arange(0.0, 20.0, 0.02)
    reference = np.column_stack([np.sin(t), np.cos(0.7 * t), 0.1 * t] + [np.zeros_like(t)] * 6)
    for delay in (0.0, 0.012, 0.31):
        measured = delayed(t, reference, delay)
        assert fit_delay([(t, reference, measured)]) == pytest.approx(delay, abs=1e-3)
        # Two flights: one delay for both, no sample of one judged against the other.
        later = t + 100.0
        assert fit_delay([(t[:500], reference[:500], measured[:500]),
                          (later[500:], reference[500:], measured[500:])]) == pytest.approx(delay, abs=2e-3)
    with pytest.raises(ValueError, match="last"):
        fit_delay([(t[:40], reference[:40], reference[:40])])


@pytest.mark.e2e
def test_tool_prints_the_fit(tmp_path):
    t, reference, measured = simulated_flight((2.0, 2.0, 2.0), (0.8, 0.8, 0.8), (0.1, 0.1, 0.1), seed=5)
    recording = tmp_path / "flight.npz"
    np.savez(recording, t_s=t, reference=reference, measured=measured)
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"), str(recording)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert lines[0].split()[:3] == ["axis", "omega", "[rad/s]"]
    north = lines[1].split()
    assert north[0] == "north" and float(north[1]) == pytest.approx(2.0, rel=0.1)
    assert "[tracking]" in lines and 'model = "custom"' in lines  # pastable into a config
    from diffwam_exec.config import parse_config, tracking_model

    pasted = parse_config("\n".join(lines[lines.index("[tracking]"):]))
    assert tracking_model(pasted.tracking, "px4").omega_rad_s[0] == pytest.approx(float(north[1]), rel=1e-2)
    bad = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"), str(tmp_path / "none.npz")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 1 and "identify_tracking_model:" in bad.stderr


def _record(path, t, reference, measured, lead_s=None, link_events=()):
    """A flight record with the channels the fit reads: config (with the lead), setpoints (the
    reference), estimates (the vehicle) and link events."""
    from diffwam_exec.record.flight_record import McapRecorder

    with McapRecorder(path) as recorder:
        recorder.write("config", float(t[0]), {"config": {}, **({} if lead_s is None else {"setpoint_lead_s": lead_s})})
        for t_s, event in link_events:
            recorder.write("link", t_s, {"event": event})
        for t_s, ref, mea in zip(t, reference, measured):
            recorder.write("setpoint", float(t_s), {"p_ned": ref[0:3], "v_ned": ref[3:6], "a_ned": ref[6:9], "yaw_rad": 0.0})
            recorder.write("estimate", float(t_s), {"s": mea, "P_diag": np.zeros(9)})


@pytest.mark.e2e
def test_only_what_the_autopilot_followed_counts_from_engagement_to_the_landing_hand_over(tmp_path):
    from diffwam_exec.record.flight_record import read_record

    t = np.arange(0.0, 10.0, 0.02)
    reference = np.zeros((t.size, 9))
    measured = np.zeros((t.size, 9))
    measured[(t < 2.0) | (t > 8.0), 2] = 0.5  # 0.5 m off before engagement and after the hand-over
    _record(tmp_path / "f.mcap", t, reference, measured,
            link_events=[(2.0, "engaged"), (8.0, "landing_handed_over"), (8.1, "disengaged")])
    record = read_record(tmp_path / "f.mcap")
    assert followed_span_s(record) == (2.0, 8.0)
    assert tracking_error_m(record)["max_m"] == 0.0
    t_kept, _, _ = tracking_from_record(record)
    assert t_kept[0] >= 2.0 and t_kept[-1] <= 8.0
    _record(tmp_path / "g.mcap", t, reference, measured)  # no link: all of it
    assert followed_span_s(read_record(tmp_path / "g.mcap")) == (-math.inf, math.inf)
    assert tracking_error_m(read_record(tmp_path / "g.mcap"))["max_m"] == pytest.approx(0.5)


@pytest.mark.e2e
def test_tool_fits_a_flight_flown_with_a_lead_as_the_delay_behind_the_setpoints(tmp_path):
    """A vehicle 0.3 s behind the reference in a flight whose setpoints led it by 0.2 s: the fit
    is 0.3 s behind the reference, so 0.5 s behind its setpoints; the section says both."""
    t, reference, _ = simulated_flight((2.0, 2.0, 2.0), (0.8, 0.8, 0.8), (0.1, 0.1, 0.1), seed=5)
    measured = delayed(t, reference, 0.3)
    _record(tmp_path / "led.mcap", t, reference, measured, lead_s=0.2)
    result = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"),
                             str(tmp_path / "led.mcap")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "its setpoints sent 0.2 s ahead" in result.stdout
    lines = result.stdout.strip().splitlines()
    from diffwam_exec.config import parse_config, setpoint_lead_s, tracking_model

    pasted = parse_config("\n".join(lines[lines.index("[tracking]"):]))
    model = tracking_model(pasted.tracking, "px4")
    assert model.delay_s == pytest.approx(0.5, abs=0.01) and setpoint_lead_s(pasted.tracking, model) == 0.2
    _record(tmp_path / "unled.mcap", t, reference, measured)
    mixed = subprocess.run([sys.executable, str(ROOT / "tools" / "identify_tracking_model.py"),
                            str(tmp_path / "led.mcap"), str(tmp_path / "unled.mcap")],
                           capture_output=True, text=True, timeout=120)
    assert mixed.returncode == 1 and "different setpoint leads" in mixed.stderr


def test_bad_recordings_are_refused():
    t = np.arange(10.0)
    with pytest.raises(ValueError, match="expected"):
        identify(t, np.zeros((10, 8)), np.zeros((10, 9)))
    with pytest.raises(ValueError, match="increasing"):
        identify(t[::-1], np.zeros((10, 9)), np.zeros((10, 9)))


def test_prediction_error_ranks_the_true_model_first():
    """On a vehicle 0.23 s late with a known loop, the true model (loop and delay) predicts where
    it will be better than the loop without the delay, and that better than a wrong loop; at zero
    horizon every model is exact up to the measurement noise."""
    from diffwam_exec.estimation.identification import prediction_error_m
    from diffwam_exec.planning.trajectory import TrackingModel

    omega, zeta, lag = (1.5, 2.5, 3.0), (0.7, 0.9, 1.1), (0.08, 0.15, 0.05)
    t, reference, measured = simulated_flight(omega, zeta, lag, seed=3, n=6000, delay_s=0.23)
    flights = [(t, reference, measured)]
    true = TrackingModel.second_order(omega, zeta, lag).error_dynamics
    wrong = TrackingModel.second_order((6.0, 6.0, 6.0), (0.3, 0.3, 0.3), (0.4, 0.4, 0.4)).error_dynamics
    for horizon in (0.2, 0.5):
        rms_true, _ = prediction_error_m(flights, true, 0.23, horizon)
        rms_undelayed, _ = prediction_error_m(flights, true, 0.0, horizon)
        rms_wrong, _ = prediction_error_m(flights, wrong, 0.23, horizon)
        assert rms_true < rms_undelayed and rms_true < rms_wrong
    assert prediction_error_m(flights, wrong, 0.0, 0.0)[0] < 3e-3  # noise 1e-3 per axis, twice
