"""The TOML configuration: defaults, every key read, and a clear error for every bad value."""

from __future__ import annotations

import math

import numpy as np
import pytest

from diffwam_exec.config import ConfigError, ExecutorConfig, load_config, parse_config, tracking_model
from diffwam_exec.mission.builtin import BUILT_IN_MISSIONS, mission_stages, proposal_source
from diffwam_exec.config import MissionConfig
from diffwam_exec.sources import RecordedSource, ScriptedSource
from diffwam_exec.planning.trajectory import AUTOPILOT_TRACKING, TrackingModel

FULL = """
[link]
heartbeat_timeout_s = 4.0
estimate_timeout_s = 2.0
telemetry_loss_s = 0.3
telemetry_abort_s = 6.0
request_offboard = false
arm = true
mode_switch_timeout_s = 20.0
arm_timeout_s = 90
takeoff_altitude_m = 2.5
land_at_end = false

[rates]
setpoint_hz = 100
telemetry_hz = 25.0
progress_s = 0
warm_up_ms = 0.25

[limits]
max_velocity_m_s = [2.0, 2.0, 1.0]
max_acceleration_m_s2 = [1.0, 1.0, 1.0]
max_jerk_m_s3 = [5.0, 5.0, 5.0]
max_yaw_rate_rad_s = 0.5

[camera]
pitch_down_deg = 15.0
lever_arm_b_m = [0.1, 0.0, 0.05]

[source]
kind = "scripted"
seed = 7
latency_p50_s = 0.8
latency_p95_s = 0.9
failure_probability = 0.1
timeout_probability = 0.05
imperfections = "none"

[tracking]
model = "custom"
omega_rad_s = [1.0, 1.5, 2.5]
zeta = [0.7, 0.7, 1.0]
accel_lag_s = [0.2, 0.2, 0.1]
delay_s = 0.25

[mission]
[[mission.stages]]
maneuver = "pass_object"
target_w = [8.0, 0.0, -2.0]
side = "left"
[[mission.stages]]
maneuver = "orbit"
target_w = [8.0, 0.0, -2.0]
direction = "right"
repetitions = 2
"""


def test_an_empty_file_is_the_defaults():
    assert parse_config("") == ExecutorConfig()


def test_every_key_is_read():
    config = parse_config(FULL)
    assert config.link.heartbeat_timeout_s == 4.0 and config.link.arm and not config.link.request_offboard
    assert config.link.takeoff_altitude_m == 2.5 and not config.link.land_at_end
    assert (config.link.mode_switch_timeout_s, config.link.arm_timeout_s) == (20.0, 90.0)
    assert config.rates.setpoint_hz == 100.0 and isinstance(config.rates.setpoint_hz, float)
    assert config.rates.progress_s == 0.0 and config.rates.warm_up_ms == 0.25
    assert config.limits.max_velocity_m_s == (2.0, 2.0, 1.0) and config.limits.max_yaw_rate_rad_s == 0.5
    assert config.camera.pitch_down_deg == 15.0 and config.camera.lever_arm_b_m == (0.1, 0.0, 0.05)
    assert config.source.seed == 7 and config.source.imperfections == "none"
    assert parse_config("").source.imperfections == "mild"
    stages = mission_stages(config.mission, (0.0, 0.0, 0.0), 0.0)
    assert [s.maneuver for s in stages] == ["pass_object", "orbit"] and stages[1].repetitions == 2
    assert stages[0].target_w.tolist() == [8.0, 0.0, -2.0]
    source = proposal_source(config)
    assert isinstance(source.source, ScriptedSource) and source.source.latency.p50_s == 0.8
    model = tracking_model(config.tracking, "px4")
    assert model.omega_rad_s.tolist() == [1.0, 1.5, 2.5] and model.delay_s == 0.25


def test_the_scheduler_section_is_read_with_its_defaults():
    default = parse_config("").scheduler
    assert (default.max_in_flight, default.miss_rate, default.terminal_tail) == (1, 0.05, True)
    config = parse_config('[scheduler]\nmax_in_flight = "auto"\nmiss_rate = 0.01\nterminal_tail = false\n').scheduler
    assert (config.max_in_flight, config.miss_rate, config.terminal_tail) == ("auto", 0.01, False)
    assert parse_config("[scheduler]\nmax_in_flight = 3\n").scheduler.max_in_flight == 3


def test_a_slow_scripted_source_is_neither_timed_out_nor_expected_at_the_thor_latency():
    """A scripted pipeline at 3.2 s: its answers time out after twice its P95, not at 2.5 s, and
    the scheduler starts from its own latency (a real source starts from the Thor prior)."""
    from diffwam_exec.config import latency_prior, scheduler_config

    slow = parse_config("[source]\nlatency_p50_s = 3.182\nlatency_p95_s = 3.242\n")
    assert scheduler_config(slow).request_timeout_s == pytest.approx(6.484)
    assert scheduler_config(parse_config("")).request_timeout_s == 5.0
    assert proposal_source(slow).source.latency.timeout_s == pytest.approx(6.484)
    prior = latency_prior(slow)
    assert (prior.L_hat_s, prior.p95_s) == (3.182, 3.242) and prior.margin_s == pytest.approx(0.07)
    assert latency_prior(parse_config('[source]\nkind = "recorded"\npath = "x.npz"\n')) is None
    scheduled = scheduler_config(parse_config("[scheduler]\nmax_in_flight = 2\nserver_slots = 1\nterminal_tail = false\n"))
    assert (scheduled.max_in_flight, scheduled.server_slots, scheduled.handoff.terminal_tail) == (2, 1, False)


def test_the_tracking_model_follows_the_autopilot():
    """"auto" (the default) takes the model identified for the heartbeat's autopilot, the generic
    one for an autopilot without one; a named model is taken whatever the heartbeat says."""
    def same(a: TrackingModel, b: TrackingModel) -> bool:
        return np.array_equal(a.error_dynamics, b.error_dynamics) and a.delay_s == b.delay_s

    auto = parse_config("").tracking
    assert sorted(AUTOPILOT_TRACKING) == ["ardupilot", "px4"]
    for kind in AUTOPILOT_TRACKING:
        assert same(tracking_model(auto, kind), TrackingModel.for_autopilot(kind))
        assert tracking_model(auto, kind).delay_s > 0.0  # real autopilots follow late
    assert same(tracking_model(auto, "other"), TrackingModel.second_order())
    assert same(tracking_model(parse_config('[tracking]\nmodel = "generic"\n').tracking, "px4"),
                TrackingModel.second_order())
    named = parse_config('[tracking]\nmodel = "ardupilot"\n').tracking
    assert same(tracking_model(named, "px4"), TrackingModel.for_autopilot("ardupilot"))


@pytest.mark.parametrize("text, names", [
    ("[lnk]\n", "lnk"),
    ("[link]\nheartbeat_timeout = 3\n", "heartbeat_timeout"),
    ("[link]\nheartbeat_timeout_s = -1.0\n", "heartbeat_timeout_s"),
    ("[link]\nheartbeat_timeout_s = \"soon\"\n", "heartbeat_timeout_s"),
    ("[link]\narm = 1\n", "arm"),
    ("[link]\nmode_switch_timeout_s = 0\n", "mode_switch_timeout_s"),
    ("[link]\narm_timeout_s = -5\n", "arm_timeout_s"),
    ("[link]\ntelemetry_loss_s = 2.0\ntelemetry_abort_s = 1.0\n", "telemetry_abort_s"),
    ("[rates]\nsetpoint_hz = 0\n", "setpoint_hz"),
    ("[rates]\nsetpoint_hz = nan\n", "setpoint_hz"),
    ("[rates]\nwarm_up_ms = -1\n", "warm_up_ms"),
    ("[rates]\ncontrol_priority = \"realtime\"\n", "control_priority"),
    ("[rates]\nfifo_priority = 0\n", r"fifo_priority must be an integer in \[1, 99\]"),
    ("[rates]\nfifo_priority = 100\n", "fifo_priority"),
    ("[rates]\ncontrol_nice = -21\n", "control_nice"),
    ("[rates]\nsource_nice = -1\n", r"source_nice must be an integer in \[0, 19\]"),
    ("[rates]\nsetpoint_hz = 200\nwarm_up_ms = 2.5\n", "warm_up_ms must be under half the setpoint period"),
    ("[limits]\nmax_velocity_m_s = [1.0, 2.0]\n", "max_velocity_m_s"),
    ("[limits]\nmax_velocity_m_s = [1.0, -2.0, 1.0]\n", "max_velocity_m_s"),
    ("[camera]\nlever_arm_b_m = [0, 0]\n", "lever_arm_b_m"),
    ("[source]\nkind = \"neural\"\n", "kind"),
    ("[source]\nfailure_probability = 1.5\n", "failure_probability"),
    ("[source]\nlatency_p50_s = 2.0\nlatency_p95_s = 1.0\n", "latency_p95_s"),
    ("[source]\nkind = \"recorded\"\n", "source.path"),
    ("[mission]\nstages = 3\n", "mission.stages"),
    ("[tracking]\nmodel = \"fast\"\n", "model"),
    ("[tracking]\ndelay_s = 0.2\n", "tracking.delay_s needs tracking.model = \"custom\""),
    ("[tracking]\nmodel = \"custom\"\ndelay_s = 3.0\n", "tracking delay"),
    ("[tracking]\nmodel = \"custom\"\nzeta = [0.7, 0.0, 1.0]\n", "zeta"),
    ("[mission]\n[[mission.stages]]\nside = \"left\"\n", "maneuver"),
    ("[scheduler]\nmax_in_flight = 0\n", r"scheduler.max_in_flight must be an integer in 1..8 or \"auto\""),
    ("[scheduler]\nmax_in_flight = \"many\"\n", "scheduler.max_in_flight"),
    ("[scheduler]\nmiss_rate = 1.0\n", r"scheduler.miss_rate must be a number in \(0, 1\)"),
    ("[scheduler]\nterminal_tail = \"yes\"\n", "scheduler.terminal_tail must be true or false"),
    ("[scheduler]\nslots = 2\n", "unknown keys"),
    ("this is not toml", "TOML"),
])
def test_bad_values_are_errors_that_name_the_key(text, names):
    with pytest.raises(ConfigError, match=names):
        parse_config(text, "flight.toml")


def test_a_bad_stage_is_an_error_naming_it():
    config = parse_config('[mission]\n[[mission.stages]]\nmaneuver = "orbit"\ndirection = "up"\n')
    with pytest.raises(ConfigError, match=r"mission.stages\[0\]"):
        mission_stages(config.mission, (0.0, 0.0, 0.0), 0.0)
    with pytest.raises(ConfigError, match="unknown mission"):
        mission_stages(MissionConfig(name="moon"), (0.0, 0.0, 0.0), 0.0)


def test_a_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(str(tmp_path / "missing.toml"))


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_built_in_missions_are_laid_out_from_the_start_pose(yaw):
    for name in BUILT_IN_MISSIONS:
        stages = mission_stages(MissionConfig(name=name), (3.0, -4.0, -2.0), yaw)
        assert stages
    demo = mission_stages(MissionConfig(name="demo"), (3.0, -4.0, -2.0), yaw)
    tree = demo[0].target_w
    assert tree[0] == pytest.approx(3.0 + 8.0 * math.cos(yaw)) and tree[1] == pytest.approx(-4.0 + 8.0 * math.sin(yaw))
    assert tree[2] == -2.0 and demo[-1].target_w[2] == 0.0  # the pad is on the ground


def test_a_recorded_source_is_built_from_its_path(tmp_path):
    from diffwam_exec.sources.proposal import Proposal
    from diffwam_exec.sources import STATUS_OK, ProposalResult, save_recording
    import numpy as np

    path = tmp_path / "r.npz"
    save_recording(path, [ProposalResult(STATUS_OK, Proposal(np.repeat(np.eye(4)[None], 39, axis=0)), 0.0, 1.0)])
    config = parse_config(f'[source]\nkind = "recorded"\npath = "{path}"\n')
    assert isinstance(proposal_source(config), RecordedSource)
