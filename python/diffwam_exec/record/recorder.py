"""The one recorder interface every decision and measurement of the executor goes through.

A record is a stream of events ``(channel, t_s, message)``: ``channel`` one of the constants
below, ``t_s`` the executor clock (s), ``message`` a JSON-compatible mapping (str keys; numbers,
strings, bools, None, lists and nested mappings; numpy arrays and scalars are converted by
``to_json_compatible``). Writers (a file format, a live view) implement ``Recorder``; the
functional core only ever calls ``write``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from diffwam_exec.errors import InvalidArgumentError

# Channels. One per kind of event, so a reader can pick what it needs.
CONFIG = "config"            # configuration and versions at start
REQUEST = "request"          # one request with all its timestamps and its outcome, when it ends
LAUNCH = "launch"            # a request launched: its condition and capture time
PROPOSAL = "proposal"        # the 39 poses, raw (capture camera frame) and lifted (world NED)
PLAN = "plan"                # a committed plan: id, why, its span and a dense sample
FALLBACK = "fallback"        # fallback entered or left
STAGE = "stage"              # a mission stage verified complete / the mission complete
SETPOINT = "setpoint"        # a setpoint sent to the autopilot
ESTIMATE = "estimate"        # a state estimate received / formed
TELEMETRY = "telemetry"      # a position message as received (autopilot frame and stamp, arrival): for replay
LINK = "link"                # link events: heartbeat, mode, loss, restore
SUMMARY = "summary"          # the executor's flight summary, when the flight ends
CHANNELS = (CONFIG, REQUEST, LAUNCH, PROPOSAL, PLAN, FALLBACK, STAGE, SETPOINT, ESTIMATE, TELEMETRY, LINK, SUMMARY)


def to_json_compatible(value: object) -> object:
    """``value`` with numpy arrays/scalars, tuples and dataclasses turned into JSON types.
    Non-finite floats become the strings "nan", "inf" and "-inf" so that every reader gets
    valid JSON; anything else raises ``InvalidArgumentError``."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        number = float(value)
        return number if math.isfinite(number) else str(number)
    if isinstance(value, np.ndarray):
        return to_json_compatible(value.tolist())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {field.name: to_json_compatible(getattr(value, field.name)) for field in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise InvalidArgumentError(f"record keys must be strings, got {key!r}")
            out[key] = to_json_compatible(item)
        return out
    if isinstance(value, Sequence):
        return [to_json_compatible(item) for item in value]
    raise InvalidArgumentError(f"cannot record a {type(value).__name__}: {value!r}")


@runtime_checkable
class Recorder(Protocol):
    """Takes every event; must not lose one that ``write`` returned from."""

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None: ...


class NullRecorder:
    """Records nothing (the default where no record is wanted)."""

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None:
        pass


class MemoryRecorder:
    """Keeps the events in a list, converted as a file writer would: for tests and summaries."""

    def __init__(self) -> None:
        self.events: list[tuple[str, float, dict]] = []

    def write(self, channel: str, t_s: float, message: Mapping[str, object]) -> None:
        if channel not in CHANNELS:
            raise InvalidArgumentError(f"unknown record channel {channel!r}; known: {CHANNELS}")
        self.events.append((channel, float(t_s), to_json_compatible(message)))

    def on(self, channel: str) -> list[tuple[float, dict]]:
        """The events of one channel, in order."""
        return [(t_s, message) for name, t_s, message in self.events if name == channel]
