"""Commit or yield at a junction: one go / yield decision per conflict, kept with hysteresis.

A conflict is a likely forecast mode that crosses or merges into the ego's path beyond the end of the
lane the ego is in (a junction's entry, a roundabout's ring segment). Per conflicting mode the
decision compares times along the ego's path (``planner.lane_choice`` samples the modes every 0.2 s
over the forecast and 2 s beyond it):

- the ego goes first if, accelerating at ``go_acceleration`` up to the lane's speed, its rear is past
  the mode's crossing point ``time_margin`` before the mode arrives there;
- the mode goes first if it has left the ego's path ``time_margin`` before the ego's front would
  reach it, driving that way.

The ego goes when every conflicting mode passes one of the two tests, and yields otherwise: it then
stops with its front at the lane's end (``Decision.stop``). Hysteresis keeps the choice from
flickering: a yielding ego goes only once the tests pass with ``hysteresis`` more margin, and a
committed ego yields again only while it can still stop before the entry at ``yield_deceleration``
and the tests fail with no margin at all. Past that point the commitment holds; only the collision rows may still brake it then, when a collision is otherwise
certain. A decision outlives a conflict that a forecast drops for a step or two by ``release``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.config import JunctionSettings
from planner.modes import ForecastModes

GO, YIELD = "go", "yield"


@dataclass(frozen=True)
class Conflicts:
    """The conflicting modes of one step, on the ego's path (arc length s, from the path's start).

    :param mode: (C,) index of each conflicting mode among the step's ``ForecastModes``
    :param arrive: (C,) time the mode first occupies the ego's path beyond the entry [s]
    :param leave: (C,) time it last occupies it (the last sample, if it stays on) [s]
    :param s: (C,) arc length where it first occupies the path [m]
    :param width: (C,) the mode's vehicle width [m]
    :param stays: (C,) whether it is still on the path at the last sample (it merges into the ego's lane)
    """

    mode: np.ndarray
    arrive: np.ndarray
    leave: np.ndarray
    s: np.ndarray
    width: np.ndarray
    stays: np.ndarray

    @property
    def count(self) -> int:
        return len(self.mode)

    def only(self, keep: np.ndarray) -> Conflicts:
        """The conflicts of the modes ``keep`` (M,) bool selects."""
        chosen = keep[self.mode]
        return Conflicts(*(getattr(self, name)[chosen] for name in ("mode", "arrive", "leave", "s", "width", "stays")))


def find_conflicts(s_items, e_items, crossing, times, lane_width: float, entry: float, modes: ForecastModes,
                   check_probability: float, length: float) -> Conflicts:  # fmt: skip
    """The likely modes (at least ``check_probability``) that cross the path beyond ``entry`` (within ``length`` metres,
    ``JunctionSettings.length``):
    when each first and last overlaps the path there, and where.

    :param s_items: (M, S) the mode samples' arc length along the path; :param e_items: (M, S) their lateral offset
    :param crossing: (M, S) whether each sample moves across the path; :param times: (S,) the samples' times [s]
    """
    overlap = np.abs(e_items) < 0.5 * lane_width + 0.5 * modes.size[:, 1, None]
    beyond = (s_items > entry) & (s_items < entry + length)
    on_path = overlap & beyond
    entering = on_path & crossing
    likely = modes.probability >= check_probability
    chosen = np.flatnonzero(likely & entering.any(axis=1) & ~on_path[:, 0])  # already on it now: a leader, not a crossing
    first = entering[chosen].argmax(axis=1)
    # The mode leaves the path at the first sample after it entered that is off it again.
    gone = ~on_path[chosen] & (np.arange(len(times)) > first[:, None])
    stays = ~gone.any(axis=1)
    last = np.where(stays, len(times) - 1, gone.argmax(axis=1) - 1)
    return Conflicts(chosen, times[first], times[last], s_items[chosen, first], modes.size[chosen, 1], stays)


def time_to_travel(distance: np.ndarray, speed: float, acceleration: float, top_speed: float) -> np.ndarray:
    """Time to drive ``distance`` (>= 0) from ``speed``, accelerating at ``acceleration`` up to ``top_speed`` [s]."""
    distance = np.maximum(np.asarray(distance, dtype=float), 0.0)
    speed = min(max(speed, 0.0), top_speed)
    ramp = (top_speed**2 - speed**2) / (2.0 * acceleration)  # distance covered while speeding up
    speeding_up = (np.sqrt(speed**2 + 2.0 * acceleration * np.minimum(distance, ramp)) - speed) / acceleration
    return speeding_up + np.maximum(distance - ramp, 0.0) / max(top_speed, 1e-9)


def passes(conflicts: Conflicts, *, s_ego: float, speed: float, top_speed: float, ego_length: float, settings: JunctionSettings,
           margin: float) -> np.ndarray:  # fmt: skip
    """(C,) whether each conflict is resolved with ``margin`` [s]: the ego clears it first, or it clears first."""
    half = 0.5 * ego_length + 0.5 * conflicts.width + settings.gap
    clear = time_to_travel(conflicts.s + half - s_ego, speed, settings.go_acceleration, top_speed)
    reach = time_to_travel(conflicts.s - half - s_ego, speed, settings.go_acceleration, top_speed)
    ego_first = clear + margin <= conflicts.arrive
    mode_first = ~conflicts.stays & (conflicts.leave + margin <= reach)
    return ego_first | mode_first


@dataclass(frozen=True)
class Decision:
    """What the ego does at the junction this step.

    :param action: "go", "yield", or "" where nothing conflicts
    :param stop: arc length where a yielding ego's centre stops (its front at the entry); inf otherwise [m]
    :param blocking: (M,) the modes that fail both tests: each would make the ego yield on its own (a scenario tree
        branches on an agent whose modes disagree on who goes first)
    """

    action: str
    stop: float
    blocking: np.ndarray


class JunctionDecision:
    """The go / yield decision across steps (one per planner; ``reset`` at a new episode).

    :param settings: margins, hysteresis and the ego's go acceleration
    :param yield_deceleration: a yield needs the ego able to stop before the entry at this rate [m/s^2]
    :param ego_length: [m]
    """

    def __init__(self, settings: JunctionSettings, *, yield_deceleration: float, ego_length: float):
        self.settings, self.yield_deceleration, self.ego_length = settings, yield_deceleration, ego_length
        self.reset()

    def reset(self) -> None:
        self.action = ""
        self.last_time = -np.inf
        self.last_conflict = -np.inf

    def evaluate(self, conflicts: Conflicts, *, s_ego: float, speed: float, top_speed: float, entry: float, margin: float) -> str:
        """"go" if every conflict passes with ``margin``, else "yield" where the ego can still stop before the entry, else "go"."""
        if conflicts.count == 0:
            return ""
        ok = passes(conflicts, s_ego=s_ego, speed=speed, top_speed=top_speed, ego_length=self.ego_length, settings=self.settings, margin=margin)
        if ok.all() or not self.can_stop(s_ego, speed, entry):
            return GO
        return YIELD

    def stop_at(self, entry: float) -> float:
        """Where a yielding ego's centre stops: its front at ``entry`` [m of arc]."""
        return entry - 0.5 * self.ego_length

    def can_stop(self, s_ego: float, speed: float, entry: float) -> bool:
        """Whether the ego can still stop with its front at ``entry`` braking at ``yield_deceleration``."""
        return self.stop_at(entry) - s_ego >= speed**2 / (2.0 * self.yield_deceleration)

    def decide(self, conflicts: Conflicts, count: int, *, s_ego: float, speed: float, top_speed: float, entry: float, time: float) -> Decision:
        """This step's decision, given the step's conflicts (of ``count`` modes) and the last step's decision."""
        s = self.settings
        if not 0.0 < time - self.last_time <= s.release:  # a new episode, or no step for a while: nothing to keep
            self.reset()
        self.last_time = time
        blocking = np.zeros(count, dtype=bool)
        stop = self.stop_at(entry)
        if conflicts.count == 0:
            # A conflict a forecast drops for a step or two is kept: the decision outlives it by ``release``.
            if time - self.last_conflict > s.release:
                self.action = ""
            return Decision(self.action, stop if self.action == YIELD else np.inf, blocking)
        self.last_conflict = time
        kwargs = dict(s_ego=s_ego, speed=speed, top_speed=top_speed, ego_length=self.ego_length, settings=s)
        if self.action == GO:  # committed: yield again only while able to stop, and only if the conflicts fail with no margin
            action = YIELD if self.can_stop(s_ego, speed, entry) and not passes(conflicts, margin=0.0, **kwargs).all() else GO
        else:  # a yielding ego needs the hysteresis on top of the margin to go
            margin = s.time_margin + (s.hysteresis if self.action == YIELD else 0.0)
            action = self.evaluate(conflicts, s_ego=s_ego, speed=speed, top_speed=top_speed, entry=entry, margin=margin)
        self.action = action
        blocking[conflicts.mode[~passes(conflicts, margin=s.time_margin, **kwargs)]] = True
        return Decision(action, stop if action == YIELD else np.inf, blocking)
