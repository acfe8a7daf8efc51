"""Junctions: where the lane the ego is in ends and traffic crosses or merges beyond it (an intersection's entry, a
roundabout's ring segment). This module owns the concept: the conflicts, the go / yield rule with its hysteresis,
the decision's memory (one junction at a time), and where a yielding ego stops.

A conflict is a likely forecast mode that crosses or merges into the ego's path beyond the entry. Per conflicting mode
the rule compares times along the ego's path (``planner.lane_choice`` samples the modes every 0.2 s over the forecast
and ``JunctionSettings.entry_lookahead`` beyond it):

- the ego goes first if, driving the path's own speed profile (``SpeedProfile``: the speed limit, the curve cap the
  QP's speed reference uses, reached at ``go_acceleration``), its rear is past the mode's crossing point
  ``time_margin`` before the mode arrives there;
- the mode goes first if it has left the ego's path ``time_margin`` before the ego's front would reach it, driving
  that way; or, for a mode that merges into the ego's lane beyond the entry (it stays on the path, moving along it),
  if it is on it ``time_margin`` before the ego's front gets there: the ego then follows it.

A mode that passes neither test fails. The ego goes when no agent puts more than ``risk`` of its probability on
failing modes (a chance constraint per crossing agent, as Nair et al. 2022 bound each obstacle's collision chance;
0: every likely mode must pass), and yields otherwise: it then stops with its front at the entry (``Decision.stop``; the QP keeps it behind that
line, ``step_data``). Hysteresis keeps the choice from flickering: a yielding ego goes only once the tests pass with
``hysteresis`` more margin, and a committed ego yields again only while it can still stop before the entry at
``yield_deceleration`` and the tests fail with no margin at all. Past that point the commitment holds; only the
collision rows may still brake it then, when a collision is otherwise certain. A decision outlives a conflict that a
forecast drops for a step or two by ``release``. It belongs to its junction: a commitment carries into the lane
beyond the entry, as a commitment (``JunctionDecision.decide``), and the decision after that lane is fresh.

The scenario tree does not branch on crossing traffic: every branch holds the plan's decision and its stop
(``planner.tree``; docs/planner.md, section 9, says why from traces).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.config import JunctionSettings
from planner.modes import ForecastModes
from planner.timing import continues

GO, YIELD = "go", "yield"


def stopping_distance(speed: float | np.ndarray, deceleration: float) -> float | np.ndarray:
    """Distance to stop from ``speed`` braking at ``deceleration`` [m]."""
    return np.square(speed) / (2.0 * deceleration)


def stopping_speed(distance: float | np.ndarray, deceleration: float) -> float | np.ndarray:
    """The speed that stops within ``distance`` (<= 0: stopped) braking at ``deceleration`` [m/s]."""
    return np.sqrt(2.0 * deceleration * np.maximum(distance, 0.0))


@dataclass(frozen=True)
class Conflicts:
    """The conflicting modes of one step, on the ego's path (arc length s, from the path's start).

    :param mode: (C,) index of each conflicting mode among the step's ``ForecastModes``
    :param arrive: (C,) time the mode first occupies the ego's path beyond the entry [s]
    :param leave: (C,) time it last occupies it (the last sample, if it stays on) [s]
    :param s: (C,) arc length where it first occupies the path [m]
    :param width: (C,) the mode's vehicle width [m]
    :param stays: (C,) whether it is still on the path at the last sample (still crossing, or merged)
    :param merges: (C,) whether it stays moving along the path: it has merged into the ego's lane, ahead of the ego
    :param probability: (C,) the mode's probability
    :param agent: (C,) the mode's agent (its row in the ``ForecastModes``' agents)
    """

    mode: np.ndarray
    arrive: np.ndarray
    leave: np.ndarray
    s: np.ndarray
    width: np.ndarray
    stays: np.ndarray
    merges: np.ndarray
    probability: np.ndarray
    agent: np.ndarray

    @property
    def count(self) -> int:
        return len(self.mode)


def find_conflicts(s_items, e_items, crossing, times, lane_width: float, entry: float, modes: ForecastModes,
                   check_probability: float, length: float) -> Conflicts:  # fmt: skip
    """The likely modes (at least ``check_probability``) that cross the path beyond ``entry`` (within ``length`` metres,
    ``JunctionSettings.length``): when each first and last overlaps the path there, and where.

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
    merges = stays & ~crossing[chosen, -1]
    return Conflicts(chosen, times[first], times[last], s_items[chosen, first], modes.size[chosen, 1], stays, merges, modes.probability[chosen],
                     modes.agent_index[chosen])  # fmt: skip


@dataclass(frozen=True)
class SpeedProfile:
    """When the ego, driving as fast as its path lets it, reaches each arc length ahead.

    The speed at each path point is the least of ``cap`` there (the speed limit, the lane's desired speed and the
    curve cap: what the QP's speed reference tracks) and what accelerating at ``acceleration`` from the ego's speed
    reaches: v(s)^2 = min(v0^2 + 2 a (s - s0), min over points j <= s of cap_j^2 + 2 a (s - s_j)). Braking into a
    curve is taken as instant, which the curve cap's look-ahead makes nearly so.

    :param s: (K,) arc lengths from the ego's on [m]; :param time: (K,) when the ego reaches them [s]
    :param speed: (K,) its speed there [m/s]
    """

    s: np.ndarray
    time: np.ndarray
    speed: np.ndarray

    MIN_SPEED = 0.1  # m/s: a cap of zero would never arrive; this arrives late enough to lose every test

    @classmethod
    def along(cls, arc: np.ndarray, cap: np.ndarray, *, s_ego: float, speed: float, acceleration: float) -> SpeedProfile:
        """:param arc: (P,) a path's points' arc lengths; :param cap: (P,) the speed allowed at each [m/s]"""
        start = int(np.searchsorted(arc, s_ego, side="right"))
        s = np.concatenate([[s_ego], arc[start:]])
        cap = np.maximum(np.concatenate([cap[max(start - 1, 0) : max(start, 1)], cap[start:]]), cls.MIN_SPEED)
        v0 = max(speed, 0.0)
        squared = 2.0 * acceleration * s + np.minimum(v0**2 - 2.0 * acceleration * s_ego, np.minimum.accumulate(cap**2 - 2.0 * acceleration * s))
        v = np.maximum(np.sqrt(np.maximum(squared, 0.0)), cls.MIN_SPEED)
        time = np.concatenate([[0.0], np.cumsum(2.0 * np.diff(s) / (v[1:] + v[:-1]))])
        return cls(s, time, v)

    def time_to(self, s: np.ndarray) -> np.ndarray:
        """(n,) when the ego reaches arc lengths ``s`` [s]: 0 behind it, at the last speed past the path's end."""
        s = np.asarray(s, dtype=float)
        beyond = np.maximum(s - self.s[-1], 0.0) / self.speed[-1]
        return np.interp(s, self.s, self.time, left=0.0) + beyond


def passes(conflicts: Conflicts, profile: SpeedProfile, *, ego_length: float, settings: JunctionSettings, margin: float) -> np.ndarray:
    """(C,) whether each conflict is resolved with ``margin`` [s]: the ego clears it first, or it clears first."""
    half = 0.5 * ego_length + 0.5 * conflicts.width + settings.gap
    ego_first = profile.time_to(conflicts.s + half) + margin <= conflicts.arrive
    reach = profile.time_to(conflicts.s - half)
    # A mode that has merged into the ego's lane is ahead of it, and the ego follows (its collision rows and the lane's
    # speed allowance keep the gap); one that crosses must have left, and one still crossing at the end never goes first.
    mode_first = np.where(conflicts.merges, conflicts.arrive + margin <= reach, ~conflicts.stays & (conflicts.leave + margin <= reach))
    return ego_first | mode_first


@dataclass(frozen=True)
class Approach:
    """The ego's approach to one junction at one step: what the rule reads.

    :param lane: the lane the ego is in, whose end is the junction's entry (the decision's key)
    :param entry: the entry's arc length along the path [m]
    :param s_ego: the ego's arc length [m]; :param speed: its speed [m/s]
    :param profile: the path's speed profile from the ego on
    :param conflicts: this step's conflicts
    :param held: the decision held from the last step at this junction ("" none)
    """

    lane: str
    entry: float
    s_ego: float
    speed: float
    profile: SpeedProfile
    conflicts: Conflicts
    held: str = ""


class JunctionRule:
    """The go / yield rule (module docstring): the same for the plan and every branch of the scenario tree.

    :param settings: margins, hysteresis, risk and the ego's go acceleration
    :param yield_deceleration: a yield needs the ego able to stop before the entry at this rate [m/s^2]
    :param ego_length: [m]
    """

    def __init__(self, settings: JunctionSettings, *, yield_deceleration: float, ego_length: float):
        self.settings, self.yield_deceleration, self.ego_length = settings, yield_deceleration, ego_length

    def stop_at(self, entry: float) -> float:
        """Where a yielding ego's centre stops: its front at ``entry`` [m of arc]."""
        return entry - 0.5 * self.ego_length

    def can_stop(self, approach: Approach) -> bool:
        """Whether the ego can still stop with its front at the entry braking at ``yield_deceleration`` (within
        ``stop_slack`` past it: an ego stopped at its line, a centimetre over it, can stay there)."""
        room = self.stop_at(approach.entry) - approach.s_ego + self.settings.stop_slack
        return room >= stopping_distance(approach.speed, self.yield_deceleration)

    def failing(self, conflicts: Conflicts, profile: SpeedProfile, margin: float) -> np.ndarray:
        """(C,) the conflicts that pass neither test with ``margin``."""
        return ~passes(conflicts, profile, ego_length=self.ego_length, settings=self.settings, margin=margin)

    def risk(self, conflicts: Conflicts, profile: SpeedProfile, margin: float) -> float:
        """The most probability any one agent puts on its conflicting modes that fail with ``margin``."""
        failing = self.failing(conflicts, profile, margin)
        if not failing.any():
            return 0.0
        return float(np.bincount(conflicts.agent[failing], weights=conflicts.probability[failing]).max())

    def action(self, approach: Approach, conflicts: Conflicts) -> str:
        """"go" or "yield" given ``conflicts`` (the approach's, or a branch's share of them)."""
        s = self.settings
        if conflicts.count == 0:
            return GO
        if approach.held == GO:  # committed: yield again only while able to stop, and only if the conflicts fail with no margin
            return YIELD if self.can_stop(approach) and self.risk(conflicts, approach.profile, 0.0) > s.risk else GO
        margin = s.time_margin + (s.hysteresis if approach.held == YIELD else 0.0)  # a yielding ego needs more to go
        return GO if self.risk(conflicts, approach.profile, margin) <= s.risk or not self.can_stop(approach) else YIELD


@dataclass(frozen=True)
class Decision:
    """What the ego does at the junction this step.

    :param action: "go", "yield", or "" where nothing conflicts
    :param stop: arc length where a yielding ego's centre stops (its front at the entry); inf otherwise [m]
    :param approach: what the rule read (None only for a decision made without one)
    """

    action: str
    stop: float
    approach: Approach | None = None


class JunctionDecision:
    """The decision across steps: one junction at a time, keyed by its entry lane (``reset`` at a new episode)."""

    def __init__(self, rule: JunctionRule):
        self.rule = rule
        self.reset()

    def reset(self) -> None:
        self.lane = None
        self.action = ""
        self.carried = False
        self.last_time = -np.inf
        self.last_conflict = -np.inf

    def decide(self, approach: Approach, time: float) -> Decision:
        """This step's decision at the approach's junction (its ``held`` is filled in here).

        A commitment carries into the lane beyond the entry it was made at (``carried``): there the ego is in the
        junction, or on its last stretch before one, and it yields again only as a committed ego does (able to stop, the
        conflicts over budget with no margin). A fresh decision there, with the margin, stopped egos inside the
        intersection in the way of the traffic they had crossed in front of. The decision after that lane is fresh."""
        s = self.rule.settings
        continuing = continues(time, self.last_time, s.release)
        if approach.lane != self.lane or not continuing:
            carried = continuing and self.action == GO and not self.carried
            self.reset()  # another junction, a new episode, or no step for a while: nothing to keep ...
            self.lane = approach.lane
            self.action, self.carried = (GO, True) if carried else ("", False)  # ... but a commitment into the junction
        self.last_time = time
        approach = replace(approach, held=self.action)
        stop = self.rule.stop_at(approach.entry)
        if approach.conflicts.count == 0:
            # A conflict a forecast drops for a step or two is kept: the decision outlives it by ``release``.
            if time - self.last_conflict > s.release:
                self.action = ""
            return Decision(self.action, stop if self.action == YIELD else np.inf, approach)
        self.last_conflict = time
        self.action = self.rule.action(approach, approach.conflicts)
        return Decision(self.action, stop if self.action == YIELD else np.inf, approach)
