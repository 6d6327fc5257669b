"""The reversal checks of handoff planning (ours): the committed plan's motion around t_h
(``MotionAtHandoff``), a transition that turns back behind the vehicle or flies backwards while
the proposal goes on (``turns_back``), a plan that turns back where the committed one does not
(``needless_reversal``), and the first proposal sample ahead of the vehicle."""

from __future__ import annotations

import math

from dataclasses import dataclass

import numpy as np

from diffwam_exec.core import SAMPLE, Reference
from diffwam_exec.record.flight_quality import REVERSAL_ANGLE_RAD, REVERSAL_WINDOW_S, reversal_episodes
from diffwam_exec.planning.handoff_config import HandoffConfig


@dataclass(frozen=True)
class MotionAtHandoff:
    """The committed plan around t_h, as every candidate's reversal check needs it (computed once
    per handoff, not per candidate): the state at t_h (14,), and the horizontal velocities of the
    last ``REVERSAL_WINDOW_S`` before t_h (every ``step_s``)."""

    t_h: float
    state: np.ndarray
    before_t: np.ndarray
    before_v: np.ndarray
    step_s: float

    @property
    def v_h(self) -> np.ndarray:
        """Horizontal velocity (2,) at t_h, m/s."""
        return self.state[SAMPLE.v_horizontal]

    @property
    def speed_m_s(self) -> float:
        return float(np.linalg.norm(self.state[SAMPLE.v_horizontal]))

    @classmethod
    def of(cls, committed: Reference, t_h: float, step_s: float = 0.05) -> MotionAtHandoff:
        state = committed.evaluate(t_h)
        before_t = np.arange(max(committed.start_s, t_h - REVERSAL_WINDOW_S), t_h, step_s)
        before_v = committed.evaluate_many(before_t)[:, SAMPLE.v_horizontal].reshape(-1, 2)
        return cls(t_h, state, before_t, before_v, step_s)


def turns_back(motion: MotionAtHandoff, transition: Reference, proposal: Reference, t_connection: float,
               min_speed_m_s: float, behind_tolerance_m: float = 0.25) -> tuple[str, str]:
    """(why the candidate transition is refused, why it is a sharp turn): "" for no. ``motion``:
    the committed plan around t_h (``MotionAtHandoff.of``).

    Only while the vehicle moves (horizontal speed at t_h at least ``min_speed_m_s``) and the
    proposal goes on forward from the connection (its horizontal velocity there within 120 degrees
    of the vehicle's); following a proposal that itself turns back is no reversal of ours.
    Refused (the issue's two impossibilities):
      * the connection lies more than ``behind_tolerance_m`` behind the vehicle, along the
        proposal's own direction of motion there: the vehicle has passed it (a point a little
        behind, where the proposal turns across the vehicle's path at an orbit's start, is joined
        by turning);
      * the transition's horizontal velocity points against the proposal's at the same time
        (more than 96 degrees apart, both faster than ``min_speed_m_s``): it flies backwards. Against the proposal's, not the
        vehicle's at t_h: along a curve the heading turns by right.
    A sharp turn: the horizontal velocity of the committed plan's last second, the transition
    and the proposal's first second after the connection turns by more than 120 degrees within
    1 s where the transition is involved: the flight-quality definition of a reversal
    (``diffwam_exec.record.flight_quality``). The planner takes such a candidate only when no other is
    feasible: a sharp turn is better than losing the update and braking to a hover.
    """
    state_h, v_h, speed, t_h, step_s = motion.state, motion.v_h, motion.speed_m_s, motion.t_h, motion.step_s
    if speed < min_speed_m_s:
        return "", ""
    target = proposal.evaluate(t_connection)
    v_c = target[SAMPLE.v_horizontal]
    speed_c = float(np.linalg.norm(v_c))
    if float(v_c @ v_h) < math.cos(REVERSAL_ANGLE_RAD) * speed_c * speed:
        return "", ""  # the proposal itself turns back: following it is not a reversal of ours
    if speed_c >= min_speed_m_s:
        behind = float((state_h[SAMPLE.p_horizontal] - target[SAMPLE.p_horizontal]) @ v_c) / speed_c
        if behind > behind_tolerance_m:
            return f"the connection lies {behind:.3f} m behind the vehicle", ""
    before = motion.before_t
    during = np.linspace(t_h, t_connection, max(2, int(math.ceil((t_connection - t_h) / step_s)) + 1))
    after = np.arange(t_connection + step_s, min(proposal.expiry_s, t_connection + REVERSAL_WINDOW_S), step_s)
    v_during = transition.evaluate_many(during)[:, SAMPLE.v_horizontal]
    v_proposal = proposal.evaluate_many(np.clip(during, proposal.start_s, proposal.expiry_s))[:, SAMPLE.v_horizontal]
    against = np.einsum("ij,ij->i", v_during, v_proposal)
    speeds = np.linalg.norm(v_during, axis=1) * np.linalg.norm(v_proposal, axis=1)
    # Against: more than 96 degrees apart (cos < -0.1), not a perpendicular join at the start.
    backwards = ((against < -0.1 * speeds) & (np.linalg.norm(v_during, axis=1) >= min_speed_m_s)
                 & (np.linalg.norm(v_proposal, axis=1) >= min_speed_m_s))
    if np.any(backwards):
        i = int(np.argmax(backwards))
        return (f"the transition flies backwards at {during[i]:.2f} s "
                f"({float(against[i] / np.linalg.norm(v_proposal[i])):.3f} m/s along the proposal)"), ""
    times = np.concatenate([before, during, after])
    v = np.concatenate([motion.before_v, v_during,
                        proposal.evaluate_many(after)[:, SAMPLE.v_horizontal].reshape(-1, 2)])
    moving = np.linalg.norm(v, axis=1) >= min_speed_m_s
    heading = np.arctan2(v[:, 1], v[:, 0])
    involved = np.zeros(times.shape[0], dtype=bool)
    involved[before.shape[0]:before.shape[0] + during.shape[0]] = True
    # Every pair (i earlier, j later) within the window, both moving, the transition in it.
    later = times[None, :] - times[:, None]
    pairs = ((later > 0.0) & (later <= REVERSAL_WINDOW_S) & moving[:, None] & moving[None, :]
             & (involved[:, None] | involved[None, :]))
    turn = np.abs((heading[None, :] - heading[:, None] + np.pi) % (2.0 * np.pi) - np.pi)
    sharp = pairs & (turn > REVERSAL_ANGLE_RAD)
    if np.any(sharp):
        i, j = np.argwhere(sharp)[0]
        return "", (f"the velocity turns by {math.degrees(turn[i, j]):.0f} deg between {times[i]:.2f} s and "
                    f"{times[j]:.2f} s")
    return "", ""


def needless_reversal(committed: Reference, new_reference: Reference, t_h: float, config: HandoffConfig) -> str:
    """Why the new plan turns back needlessly ("" if it does not): over ``reversal_horizon_s``
    from t_h (with the committed plan's second before), its horizontal velocity reverses (the
    flight-quality definition: more than 120 degrees within 1 s, faster than
    ``reversal_speed_m_s``), the committed plan does not over the same span, and the retreat (how
    far the new plan goes back, along the direction the vehicle moved in when the reversal began,
    from the furthest point it reached) is under ``reversal_retreat_m``. That is a model
    disagreeing by a few decimetres about where to stop (a corner, a pad): the committed plan
    already stops about there, and flying it is smoother than chasing the stop backwards. A
    target really behind (a longer retreat) is flown back to, and so is any when the committed
    plan has less than ``reversal_keep_s`` left after t_h and ends faster than
    ``reversal_end_speed_m_s``: a reversal is better than a fallback that brakes. (A committed
    plan that ends slower, as one that stops at a leg's end or over a pad does, is kept to its
    end: a fallback from it is hardly a motion.) A committed plan that turns back itself excuses
    the new one only if it does so as soon (its reversal starts before the new one's ends); one
    that turns back later may still be spared by the next handoff.
    (Stopping the new plan where it would turn back, with a time-optimal brake, was tried
    instead: its jerk doubled the flights' integral of |j|^2.)"""
    slow_at_end = float(np.linalg.norm(committed.evaluate(committed.expiry_s)[SAMPLE.v_horizontal])) < config.reversal_end_speed_m_s
    if committed.expiry_s - t_h < config.reversal_keep_s and not slow_at_end:
        return ""  # refusing would leave too little of the committed plan for the next request: a fallback
    step = 0.05
    t_from = max(committed.start_s, t_h - REVERSAL_WINDOW_S)
    t_to = min(new_reference.expiry_s, t_h + config.reversal_horizon_s)
    before = np.arange(t_from, t_h, step)
    after = np.append(np.arange(t_h, t_to, step), t_to)
    v_before = committed.evaluate_many(before)[:, SAMPLE.v] if before.size else np.empty((0, 3))
    new = new_reference.evaluate_many(after)
    times = np.concatenate([before, after])
    velocities = np.concatenate([v_before, new[:, SAMPLE.v]])
    turned = [episode for episode in reversal_episodes(times, velocities, REVERSAL_WINDOW_S, config.reversal_speed_m_s,
                                                       REVERSAL_ANGLE_RAD) if episode[1] >= t_h]
    if not turned:
        return ""
    t_start, t_end = turned[0]
    old_times = np.append(np.arange(t_from, min(committed.expiry_s, t_to), step), min(committed.expiry_s, t_to))
    if any(old_start <= t_end for old_start, _ in reversal_episodes(
            old_times, committed.evaluate_many(old_times)[:, SAMPLE.v], REVERSAL_WINDOW_S, config.reversal_speed_m_s,
            REVERSAL_ANGLE_RAD)):
        return ""  # the committed plan turns back as well, as soon: the new one is no worse
    v_start = velocities[int(np.searchsorted(times, t_start)), 0:2]
    along = (new[:, SAMPLE.p_horizontal] - new[0, 0:2]) @ (v_start / np.linalg.norm(v_start))
    retreat = float(np.max(np.maximum.accumulate(along) - along))
    if retreat >= config.reversal_retreat_m:
        return ""
    return (f"the plan turns back between {t_start:.2f} s and {t_end:.2f} s, {retreat:.2f} m "
            f"(under {config.reversal_retreat_m:g} m), where the committed plan does not")


def first_sample_ahead(motion: MotionAtHandoff, p_w_bk: np.ndarray, alignment, covered: int,
                       config: HandoffConfig) -> int:
    """The first proposal sample after ``covered`` that does not lie behind the vehicle at t_h
    (along its horizontal velocity), searched no further than the progress the vehicle can have
    made (``projection_window`` x the executed progress): ``covered`` when the vehicle hovers or
    none qualifies. Proximity beyond the distance flown never counts."""
    state, speed = motion.state, motion.speed_m_s
    if speed < config.reversal_speed_m_s:
        return covered
    forward = motion.v_h / speed
    limit = (config.progress.projection_window * alignment.executed_progress + config.progress.progress_tolerance_m)
    window = int(np.searchsorted(alignment.proposal_progress, limit, side="right"))
    for k in range(covered + 1, window):
        if float((p_w_bk[k, 0:2] - state[SAMPLE.p_horizontal]) @ forward) >= 0.0:
            return k - 1
    return covered
