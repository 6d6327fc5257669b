"""The executor's TOML configuration (``diffwam-exec --config FILE``).

Every key is optional (the defaults below are the built-in ones); an unknown section or key, a
value of the wrong type or out of range is an error naming the key (``ConfigError``). Units are
in the key names. Example (all defaults except the mission)::

    [link]
    heartbeat_timeout_s = 10.0     # no autopilot heartbeat by then: exit 3
    estimate_timeout_s = 5.0       # no position estimate by then: exit 4
    telemetry_loss_s = 0.5         # no accepted position for this long: fallback (brake, hold)
    telemetry_abort_s = 10.0       # lost this long: stop streaming, the autopilot's failsafe acts; exit 5
    request_offboard = true        # switch PX4 to OFFBOARD / ArduPilot to GUIDED once streaming
    arm = false                    # arm (MAV_CMD_COMPONENT_ARM_DISARM) after the mode switch
    mode_switch_timeout_s = 60.0   # OFFBOARD/GUIDED refused "for now" (TEMPORARILY_REJECTED, IN_PROGRESS,
                                   # ArduPilot's FAILED): asked again with backoff until then; then exit 6
    arm_timeout_s = 60.0           # the same for arming and ArduPilot's take-off (pre-arm checks settling)
    takeoff_altitude_m = 0.0       # > 0: ArduPilot MAV_CMD_NAV_TAKEOFF to this height first
    land_at_end = true             # MAV_CMD_NAV_LAND once a mission ending in "land" completes
    land_handover_height_m = 0.5   # > 0: land proposals stop this high over the pad, where the executor
                                   # sends MAV_CMD_NAV_LAND and the autopilot touches down (0: fly down)
    ardupilot_guid_timeout_s = 0.5 # ArduPilot: GUID_TIMEOUT set at engagement (restored at a clean exit),
                                   # so a dead executor's last setpoint is extrapolated this long (0: keep)
    reengage = false               # after the autopilot left OFFBOARD/GUIDED (its failsafe, a pilot),
                                   # request it again once the link is healthy (else: stay out)
    signing_key_file = ""          # MAVLink 2 signing key (64 hex characters, chmod 600): sign all sent
    require_signing = false        # with a key: accept only signed messages
    allowed_ids = []               # "SYSTEM:COMPONENT" senders to accept; empty: the autopilot's own

    [rates]
    setpoint_hz = 50.0             # SET_POSITION_TARGET_LOCAL_NED stream (PX4 needs > 2 Hz)
    telemetry_hz = 50.0            # requested LOCAL_POSITION_NED / ATTITUDE_QUATERNION rate
    progress_s = 1.0               # terminal progress line period (0: none)
    warm_up_ms = 1.0               # wake this long before a tick: make its frame, warm the caches, spin (0: off)

    [limits]                       # MotionLimits: per axis north, east, down; then yaw
    max_velocity_m_s = [5.0, 5.0, 2.0]
    max_acceleration_m_s2 = [3.0, 3.0, 2.0]
    max_jerk_m_s3 = [10.0, 10.0, 10.0]
    max_yaw_rate_rad_s = 1.5

    [camera]                       # B_T_C: a forward camera, pitched down, at a lever arm
    pitch_down_deg = 0.0
    lever_arm_b_m = [0.0, 0.0, 0.0]
    mount = "fixed"                # "fixed" to the body; "stabilised": a gimbal holds it level (at
                                   # pitch_down_deg below the horizon), its heading the body's; "gimbal":
                                   # B_T_C from the gimbal's GIMBAL_DEVICE_ATTITUDE_STATUS reports
    frames = "clock"               # where capture times come from: "clock" (a frame every frame_s, now;
                                   # for sources that ignore the image), "mavlink" (CAMERA_TRIGGER /
                                   # CAMERA_IMAGE_CAPTURED) or "device" (an OpenCV / V4L2 camera)
    frame_s = 0.1                  # the clock source's frame period
    device = ""                    # frames = "device": /dev/videoN or a camera index
    frame_silence_s = 2.0          # no frame this long while a mission is active: a warning

    [source]
    kind = "scripted"              # "scripted" (closed-form maneuvers) or "recorded" (path = ...npz)
    seed = 0
    latency_p50_s = 1.080          # DiffWAM-Flash on AGX Thor
    latency_p95_s = 1.101
    failure_probability = 0.0
    timeout_probability = 0.0
    process = true                 # run the source in its own process (the GIL: see the README)
    imperfections = "mild"         # "mild" (0.1 m noise, 3 % scale, 0.15 m target disagreement),
                                   # "model_like" (0.25 m, 8 %, 0.5 m: DiffWAM-sized errors) or "none"

    [tracking]                     # the tracking model of Phi (how the vehicle follows its setpoints)
    model = "auto"                 # "auto": the one identified for the autopilot the heartbeat names
                                   # (PX4, ArduPilot; the built-in vehicle's with --sim), "generic",
                                   # "px4", "ardupilot", or "custom" with the four keys below
                                   # (tools/identify_tracking_model.py prints them for a flight record)
    omega_rad_s = [2.0, 2.0, 3.0]  # custom: natural frequency per axis north, east, down
    zeta = [0.8, 0.8, 0.9]         # custom: damping per axis
    accel_lag_s = [0.1, 0.1, 0.05] # custom: acceleration lag per axis
    delay_s = 0.0                  # custom: how late the vehicle follows its setpoints
    # lead_s = 0.3                 # send the setpoints this far ahead of the reference (p + lead v,
                                   # v + lead a); absent: the model's delay, so the vehicle flies the
                                   # reference itself (0: send the reference as it is)

    [scheduler]
    max_in_flight = 1              # requests in flight at once (1..8), or "auto" (from L̂ and the horizon)
    server_slots = 0               # the model server's parallel slots (0: as many as max_in_flight)
    miss_rate = 0.05               # ε: results the latency margin may let arrive after their t_h
    terminal_tail = true           # every plan ends in its own brake to hover: R = 0 at its start

    [mission]
    name = "demo"                  # a built-in mission (see mission/builtin.py), or give stages:
    # [[mission.stages]]
    # maneuver = "pass_object"
    # target_w = [8.0, 0.0, -2.0]
    # side = "left"
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

from diffwam_exec.errors import InvalidArgumentError
from diffwam_exec.planning.limits import MAX_TRACKING_DELAY_S, MotionLimits
from diffwam_exec.planning.handoff_config import HandoffConfig
from diffwam_exec.scheduling.latency import DEFAULT_MARGIN_FLOOR_S, LatencyEstimate
from diffwam_exec.scheduling.launching import checked_max_in_flight
from diffwam_exec.scheduling.scheduler import SchedulerConfig


class ConfigError(InvalidArgumentError):
    """A configuration file that cannot be used; the message names the file and key."""


@dataclass(frozen=True)
class LinkConfig:
    heartbeat_timeout_s: float = 10.0
    estimate_timeout_s: float = 5.0
    telemetry_loss_s: float = 0.5
    telemetry_abort_s: float = 10.0
    request_offboard: bool = True
    arm: bool = False
    mode_switch_timeout_s: float = 60.0
    arm_timeout_s: float = 60.0
    takeoff_altitude_m: float = 0.0
    land_at_end: bool = True
    land_handover_height_m: float = 0.5
    ardupilot_guid_timeout_s: float = 0.5
    reengage: bool = False
    signing_key_file: str = ""
    require_signing: bool = False
    allowed_ids: tuple[str, ...] = ()

    def allowed_pairs(self) -> list[tuple[int, int]]:
        """``allowed_ids`` as (system, component) pairs."""
        return [tuple(int(part) for part in text.split(":")) for text in self.allowed_ids]


@dataclass(frozen=True)
class RatesConfig:
    setpoint_hz: float = 50.0
    telemetry_hz: float = 50.0
    progress_s: float = 1.0
    warm_up_ms: float = 1.0
    control_priority: str = "auto"  # the control thread: SCHED_FIFO, else nice, where permitted
    fifo_priority: int = 10
    control_nice: int = -10
    source_nice: int = 0            # the proposal source's process: this much nicer


@dataclass(frozen=True)
class CameraConfig:
    pitch_down_deg: float = 0.0
    lever_arm_b_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount: str = "fixed"
    frames: str = "clock"
    frame_s: float = 0.1
    device: str = ""
    frame_silence_s: float = 2.0


@dataclass(frozen=True)
class SourceConfig:
    kind: str = "scripted"
    path: str = ""
    seed: int = 0
    latency_p50_s: float = 1.080
    latency_p95_s: float = 1.101
    failure_probability: float = 0.0
    timeout_probability: float = 0.0
    imperfections: str = "mild"
    process: bool = True


@dataclass(frozen=True)
class SchedulerSection:
    """``[scheduler]``: requests in flight (an integer 1..8 or "auto"), the margin's target miss
    rate ε, and whether every plan ends in its own brake to hover (R = 0 at its start)."""

    max_in_flight: int | str = 1
    server_slots: int = 0  # the model server's parallel slots; 0: as many as max_in_flight
    miss_rate: float = 0.05
    terminal_tail: bool = True


@dataclass(frozen=True)
class TrackingConfig:
    model: str = "auto"
    omega_rad_s: tuple[float, float, float] = (2.0, 2.0, 3.0)
    zeta: tuple[float, float, float] = (0.8, 0.8, 0.9)
    accel_lag_s: tuple[float, float, float] = (0.1, 0.1, 0.05)
    delay_s: float = 0.0
    lead_s: float | None = None  # None: "auto", the model's delay (setpoint_lead_s)


@dataclass(frozen=True)
class MissionConfig:
    name: str = "demo"
    stages: tuple[Mapping[str, object], ...] = ()


@dataclass(frozen=True)
class ExecutorConfig:
    link: LinkConfig = field(default_factory=LinkConfig)
    rates: RatesConfig = field(default_factory=RatesConfig)
    limits: MotionLimits = field(default_factory=MotionLimits)
    camera: CameraConfig = field(default_factory=CameraConfig)
    source: SourceConfig = field(default_factory=SourceConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    scheduler: SchedulerSection = field(default_factory=SchedulerSection)


MAX_LEAD_S = MAX_TRACKING_DELAY_S  # no lead beyond the longest delay a tracking model may have
_POSITIVE = {"heartbeat_timeout_s", "estimate_timeout_s", "telemetry_loss_s", "telemetry_abort_s", "setpoint_hz",
             "mode_switch_timeout_s", "arm_timeout_s",
             "telemetry_hz", "latency_p50_s", "latency_p95_s", "frame_s", "frame_silence_s"}
_NON_NEGATIVE = {"takeoff_altitude_m", "progress_s", "seed", "warm_up_ms", "land_handover_height_m",
                 "ardupilot_guid_timeout_s", "delay_s"}
_PROBABILITY = {"failure_probability", "timeout_probability"}
_CHOICES = {"kind": ("scripted", "recorded"), "imperfections": ("mild", "model_like", "none"),
            "frames": ("clock", "mavlink", "device"), "mount": ("fixed", "stabilised", "gimbal"),
            "model": ("auto", "generic", "px4", "ardupilot", "custom"),
            "control_priority": ("auto", "fifo", "nice", "off")}
_INT_RANGES = {"server_slots": (0, 8), "fifo_priority": (1, 99), "control_nice": (-20, 19), "source_nice": (0, 19)}


def _is_id_pair(text: str) -> bool:
    parts = text.split(":")
    return len(parts) == 2 and all(p.isdigit() and 0 <= int(p) <= 255 for p in parts)


def _value(where: str, name: str, value: object, default: object) -> object:
    """``value`` checked against the type of ``default`` and the range rules of ``name``."""
    if name == "max_in_flight":
        try:
            return checked_max_in_flight(value)
        except InvalidArgumentError as error:
            raise ConfigError(f"{where}.{error}") from None
    if name == "miss_rate":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < 1.0:
            raise ConfigError(f"{where}.{name} must be a number in (0, 1), got {value!r}")
        return float(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{where}.{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}.{name} must be an integer, got {value!r}")
        low, high = _INT_RANGES.get(name, (-math.inf, math.inf))
        if not low <= value <= high:
            raise ConfigError(f"{where}.{name} must be an integer in [{low}, {high}], got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}.{name} must be a finite number, got {value!r}")
        value = float(value)
    elif isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{where}.{name} must be a string, got {value!r}")
        if name in _CHOICES and value not in _CHOICES[name]:
            raise ConfigError(f"{where}.{name} must be one of {_CHOICES[name]}, got {value!r}")
        return value
    elif name == "lead_s":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= MAX_LEAD_S:
            raise ConfigError(f"{where}.{name} must be a number of seconds in [0, {MAX_LEAD_S:g}], got {value!r}")
        return float(value)
    elif name == "allowed_ids":
        if not isinstance(value, list) or not all(isinstance(v, str) and _is_id_pair(v) for v in value):
            raise ConfigError(f"{where}.{name} must be a list of \"SYSTEM:COMPONENT\" strings with ids in 0..255, "
                              f"got {value!r}")
        return tuple(value)
    elif isinstance(default, tuple):
        if (not isinstance(value, list) or len(value) != len(default)
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
            raise ConfigError(f"{where}.{name} must be a list of {len(default)} finite numbers, got {value!r}")
        return tuple(float(v) for v in value)
    if name in _POSITIVE and not value > 0:
        raise ConfigError(f"{where}.{name} must be > 0, got {value!r}")
    if name in _NON_NEGATIVE and not value >= 0:
        raise ConfigError(f"{where}.{name} must be >= 0, got {value!r}")
    if name in _PROBABILITY and not 0.0 <= value <= 1.0:
        raise ConfigError(f"{where}.{name} must be in [0, 1], got {value!r}")
    return value


def _section(where: str, table: object, default):
    if not isinstance(table, Mapping):
        raise ConfigError(f"[{where}] must be a table, got {table!r}")
    known = {f.name: f for f in fields(default)}
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ConfigError(f"[{where}]: unknown keys {unknown}; known: {sorted(known)}")
    changes = {name: _value(where, name, value, getattr(default, name)) for name, value in table.items()}
    return replace(default, **changes)


def _limits(table: object) -> MotionLimits:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[limits] must be a table, got {table!r}")
    known = {f.name for f in fields(MotionLimits)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"[limits]: unknown keys {unknown}; known: {sorted(known)}")
    try:
        return MotionLimits(**{k: tuple(v) if isinstance(v, list) else v for k, v in table.items()})
    except (InvalidArgumentError, TypeError, ValueError) as error:
        raise ConfigError(f"[limits]: {error}") from None


def _mission(table: object) -> MissionConfig:
    if not isinstance(table, Mapping):
        raise ConfigError(f"[mission] must be a table, got {table!r}")
    unknown = sorted(set(table) - {"name", "stages"})
    if unknown:
        raise ConfigError(f"[mission]: unknown keys {unknown}; known: ['name', 'stages']")
    name = table.get("name", "" if "stages" in table else "demo")
    if not isinstance(name, str):
        raise ConfigError(f"mission.name must be a string, got {name!r}")
    stages = table.get("stages", [])
    if not isinstance(stages, list) or not all(isinstance(s, Mapping) for s in stages):
        raise ConfigError("mission.stages must be an array of tables ([[mission.stages]])")
    for i, stage in enumerate(stages):
        if not isinstance(stage.get("maneuver"), str):
            raise ConfigError(f"mission.stages[{i}] needs maneuver = \"...\"")
    return MissionConfig(name, tuple(dict(s) for s in stages))


def parse_config(text: str, where: str = "<config>") -> ExecutorConfig:
    """An ``ExecutorConfig`` from TOML ``text``; ``where`` names it in errors."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{where}: not valid TOML: {error}") from None
    config = ExecutorConfig()
    unknown = sorted(set(document) - {f.name for f in fields(ExecutorConfig)})
    if unknown:
        raise ConfigError(f"{where}: unknown sections {unknown}; known: {[f.name for f in fields(ExecutorConfig)]}")
    try:
        changes = {}
        for name in ("link", "rates", "camera", "source", "tracking", "scheduler"):
            if name in document:
                changes[name] = _section(name, document[name], getattr(config, name))
        if "limits" in document:
            changes["limits"] = _limits(document["limits"])
        if "mission" in document:
            changes["mission"] = _mission(document["mission"])
    except ConfigError as error:
        raise ConfigError(f"{where}: {error}") from None
    config = replace(config, **changes)
    if config.source.kind == "recorded" and not config.source.path:
        raise ConfigError(f"{where}: source.kind = \"recorded\" needs source.path")
    if config.source.latency_p95_s < config.source.latency_p50_s:
        raise ConfigError(f"{where}: source.latency_p95_s must be >= latency_p50_s")
    if config.link.require_signing and not config.link.signing_key_file:
        raise ConfigError(f"{where}: link.require_signing needs link.signing_key_file")
    if config.rates.warm_up_ms >= 500.0 / config.rates.setpoint_hz:
        raise ConfigError(f"{where}: rates.warm_up_ms must be under half the setpoint period "
                          f"({500.0 / config.rates.setpoint_hz:g} ms at {config.rates.setpoint_hz:g} Hz)")
    if config.camera.frames == "device" and not config.camera.device:
        raise ConfigError(f"{where}: camera.frames = \"device\" needs camera.device (/dev/videoN or an index)")
    if config.link.ardupilot_guid_timeout_s and not 0.1 <= config.link.ardupilot_guid_timeout_s <= 5.0:
        raise ConfigError(f"{where}: link.ardupilot_guid_timeout_s must be 0 (keep) or in [0.1, 5] s "
                          "(ArduPilot's range)")
    custom = {"omega_rad_s", "zeta", "accel_lag_s", "delay_s"} & set(document.get("tracking", {}))
    if custom and config.tracking.model != "custom":
        raise ConfigError(f"{where}: tracking.{sorted(custom)[0]} needs tracking.model = \"custom\"")
    if config.tracking.model == "custom":
        try:
            tracking_model(config.tracking, "")
        except InvalidArgumentError as error:
            raise ConfigError(f"{where}: [tracking]: {error}") from None
    if config.link.telemetry_abort_s < config.link.telemetry_loss_s:
        raise ConfigError(f"{where}: link.telemetry_abort_s must be >= telemetry_loss_s")
    return config


def load_config(path: str) -> ExecutorConfig:
    try:
        with open(path, "rb") as handle:
            text = handle.read().decode("utf-8")
    except OSError as error:
        raise ConfigError(f"cannot read config {path}: {error.strerror}") from None
    return parse_config(text, path)


def setpoint_lead_s(tracking: TrackingConfig, model) -> float:
    """How far ahead of the reference the setpoints are sent (s): ``tracking.lead_s`` when set,
    else the tracking model's delay, so that an autopilot that follows its setpoints that late
    flies the reference itself (PX4 SIH: 0.30 s, vehicle-vs-reference P95 0.6 -> 0.2 m)."""
    return model.delay_s if tracking.lead_s is None else tracking.lead_s


def tracking_model(tracking: TrackingConfig, autopilot: str):
    """The ``TrackingModel`` that ``[tracking]`` asks for; "auto" takes the one identified for the
    heartbeat's ``autopilot`` ("px4", "ardupilot"), the generic one for any other."""
    from diffwam_exec.planning.trajectory import AUTOPILOT_TRACKING, TrackingModel  # trajectory loads the core

    if tracking.model == "custom":
        return TrackingModel.second_order(tracking.omega_rad_s, tracking.zeta, tracking.accel_lag_s,
                                          delay_s=tracking.delay_s)
    if tracking.model == "auto":
        kind = autopilot if autopilot in AUTOPILOT_TRACKING else "generic"
        return TrackingModel.for_autopilot(kind)
    return TrackingModel.for_autopilot(tracking.model)


def scheduler_config(config: ExecutorConfig) -> SchedulerConfig:
    """The scheduler's options from ``[scheduler]``, ``[rates]`` (its tick) and ``[limits]``; a
    scripted source's request times out after twice its P95 at the earliest."""
    section = config.scheduler
    timeout_s = SchedulerConfig.request_timeout_s
    if config.source.kind == "scripted":
        timeout_s = max(timeout_s, 2.0 * config.source.latency_p95_s)
    return SchedulerConfig(tick_period_s=1.0 / config.rates.setpoint_hz, max_in_flight=section.max_in_flight,
                           server_slots=section.server_slots or None, request_timeout_s=timeout_s,
                           handoff=HandoffConfig(limits=config.limits, terminal_tail=section.terminal_tail))


def latency_prior(config: ExecutorConfig) -> LatencyEstimate | None:
    """The latency model's prior: a scripted source's own P50 / P95 (its latency is known), else
    None (the paper's DiffWAM-Flash on AGX Thor)."""
    source = config.source
    if source.kind != "scripted":
        return None
    return LatencyEstimate(source.latency_p50_s, source.latency_p95_s - source.latency_p50_s + DEFAULT_MARGIN_FLOOR_S,
                           source.latency_p50_s, source.latency_p95_s, samples=1)
