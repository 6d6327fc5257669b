"""The two autopilots the simulated vehicle can be: mode numbering and the rules that differ
between PX4 and ArduCopter (the table in the package's docstring)."""

from __future__ import annotations

import math
from typing import Optional

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from diffwam_exec.errors import InvalidArgumentError


# Internal mode names. The kind says what the vehicle does in it.
KIND_EXTERNAL, KIND_HOLD, KIND_LAND = "external", "hold", "land"

_PX4_MODES = {  # name: ((main, sub), kind)
    "POSCTL": ((3, 0), KIND_HOLD),
    "OFFBOARD": ((6, 0), KIND_EXTERNAL),
    "AUTO.LOITER": ((4, 3), KIND_HOLD),
    "AUTO.LAND": ((4, 6), KIND_LAND),
}
_ARDUPILOT_MODES = {  # name: (number, kind)
    "STABILIZE": (0, KIND_HOLD),
    "GUIDED": (4, KIND_EXTERNAL),
    "LOITER": (5, KIND_HOLD),
    "LAND": (9, KIND_LAND),
}
_MODE_ALIASES = {
    "px4": {"POSCTL": "POSCTL", "POSITION": "POSCTL", "OFFBOARD": "OFFBOARD", "GUIDED": "OFFBOARD",
            "AUTO.LOITER": "AUTO.LOITER", "LOITER": "AUTO.LOITER", "HOLD": "AUTO.LOITER",
            "AUTO.LAND": "AUTO.LAND", "LAND": "AUTO.LAND"},
    "ardupilot": {"STABILIZE": "STABILIZE", "GUIDED": "GUIDED", "OFFBOARD": "GUIDED", "LOITER": "LOITER",
                  "HOLD": "LOITER", "POSCTL": "LOITER", "LAND": "LAND"},
}


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode as PX4 packs it: main mode in bits 16-23, sub mode in bits 24-31."""
    return (int(main_mode) << 16) | (int(sub_mode) << 24)

# ----------------------------------------------------------------------------------------------
# Persona: mode numbering and the rules that differ between the autopilots


class Persona:
    name: str
    autopilot: int
    refused: int  # MAV_RESULT for "not now"
    unknown_mode: int  # MAV_RESULT for a mode it does not have
    no_custom_mode: int  # MAV_RESULT for a mode change without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    default_mode: str
    modes: dict

    def kind(self, mode: str) -> str:
        return self.modes[mode][1]

    def canonical_mode(self, requested: str) -> str:
        try:
            return _MODE_ALIASES[self.name][requested.strip().upper()]
        except KeyError:
            raise InvalidArgumentError(f"unknown {self.name} mode {requested!r}; known: "
                                       f"{', '.join(sorted(self.modes))}") from None

    def custom_mode(self, mode: str) -> int:
        raise NotImplementedError

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        raise NotImplementedError

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        raise NotImplementedError


class Px4Persona(Persona):
    name, autopilot = "px4", mavlink.MAV_AUTOPILOT_PX4
    refused, unknown_mode = mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED
    no_custom_mode = mavlink.MAV_RESULT_DENIED
    default_mode, modes = "POSCTL", _PX4_MODES

    def custom_mode(self, mode: str) -> int:
        return px4_custom_mode(*self.modes[mode][0])

    def _by_numbers(self, main: int, sub: int) -> Optional[str]:
        for name, ((m, s), _) in self.modes.items():
            if m == main and (s == sub or m != 4):
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        if not (math.isfinite(param2) and math.isfinite(param3)):
            return None
        return self._by_numbers(int(param2), int(param3))

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        return self._by_numbers((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


class ArduPilotPersona(Persona):
    name, autopilot = "ardupilot", mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    refused, unknown_mode = mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_FAILED
    no_custom_mode = mavlink.MAV_RESULT_UNSUPPORTED
    default_mode, modes = "STABILIZE", _ARDUPILOT_MODES

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode][0]

    def mode_from_custom(self, custom_mode: int) -> Optional[str]:
        for name, (number, _) in self.modes.items():
            if number == custom_mode:
                return name
        return None

    def mode_from_command(self, param2: float, param3: float) -> Optional[str]:
        return self.mode_from_custom(int(param2)) if math.isfinite(param2) else None


PERSONAS = {"px4": Px4Persona, "ardupilot": ArduPilotPersona}
