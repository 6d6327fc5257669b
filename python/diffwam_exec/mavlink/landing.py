"""The ground under the flight: the floor no plan may go below, and the hand-over of the
touchdown to the autopilot's own landing over the pad."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from diffwam_exec.core import SAMPLE
from diffwam_exec.mavlink.protocol import LinkError
from diffwam_exec.record.recorder import LINK


GROUND_CLEARANCE_M = 0.2
"""No accepted plan goes closer to the ground than this (less where the landing hands over lower)."""


class LandingHandover:
    """``MavlinkExecutor``'s ground and landing; it works on the shell's state (``core``, ``link``,
    ``estimator``, ``scheduler_config``) and is only used as that class's base."""

    def _hand_over_landing(self, now: float) -> None:
        """Over the pad at the hand-over height (``land_handover_height_m``; the land stage's
        proposals stop there), MAV_CMD_NAV_LAND: the autopilot touches down with its own land
        detector, and no setpoint is ever sent into the ground. Sent from a thread of its own
        (it waits for the ACK); a refusal is said and retried 2 s later."""
        handover_m = self.config.link.land_handover_height_m
        stage = self.core.mission.active_stage
        if (handover_m <= 0.0 or self._landing_handed_over or stage is None or stage.maneuver != "land"
                or not self.core.engaged or now - self._t_land_request_s < 2.0):
            return
        estimate = self.estimator.estimate()
        if estimate is None:
            return
        pad = np.asarray(stage.target_w, dtype=np.float64)
        off_centre_m = math.hypot(estimate.s[0] - pad[0], estimate.s[1] - pad[1])
        height_m = pad[2] - estimate.s[2]
        if (off_centre_m > float(stage.params.get("pad_radius_m", 0.5)) or height_m > handover_m + 0.15
                or np.linalg.norm(estimate.s[SAMPLE.v]) > 0.3):
            return
        self._t_land_request_s = now

        def land() -> None:
            try:
                self.link.land()
            except LinkError as error:
                self._say(f"warning: land command: {error} (trying again)")
                return
            self._landing_handed_over = True
            self.recorder.write(LINK, self.clock.now_s(), {"event": "landing_handed_over", "height_m": height_m,
                                                           "off_centre_m": off_centre_m})
            self._say(f"landing: over the pad ({off_centre_m:.2f} m off centre, {height_m:.2f} m up), "
                      "MAV_CMD_NAV_LAND accepted: the autopilot touches down")

        self._start_thread(land, "mavlink-land")

    def _take_ground(self, ground_down_m: float) -> None:
        """No plan is accepted that goes lower than the ground (NED down) less the clearance (the
        landing hands over higher up); a proposal that would is rejected (below_floor) and the
        plan flown goes on. The link's lead keeps above it too."""
        self.ground_down_m = ground_down_m
        clearance_m = min(GROUND_CLEARANCE_M, self.config.link.land_handover_height_m)
        self.scheduler_config = replace(self.scheduler_config, handoff=replace(
            self.scheduler_config.handoff, floor_down_m=self.ground_down_m - clearance_m))
        self.link.setpoint_floor_down_m = self.ground_down_m - clearance_m
