"""Lane choice: which lane the ego follows this step, by a cost with hysteresis, and the speed it allows
(the allowance itself: ``planner.speed_allowance``; whether a change is safe: ``planner.gap_acceptance``).

Works on the lane graph (``planner.lanes``) and the stacked forecast modes (``planner.modes``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from planner.config import JunctionSettings, LaneChoiceSettings
from planner.errors import PlanningError
from planner.gap_acceptance import gap_is_safe
from planner.junction import Approach, Decision, JunctionDecision, JunctionRule, SpeedProfile, find_conflicts, stopping_speed
from planner.lanes import LaneGraph, ReferencePath
from planner.modes import ForecastModes
from planner.route import RouteEdge
from planner.speed_allowance import expected_allowance, speed_allowed
from planner.timing import continues


@dataclass
class LaneChoice:
    """The lane the planner follows this step, and why.

    :param path: reference path along the chosen lane and its successors
    :param lane_id: id of the chosen lane at the ego's position
    :param costs: {candidate lane id: cost in m/s-equivalent; inf where changing there is unsafe}
    :param speed: the speed the chosen lane allows now (desired speed capped by the traffic ahead) [m/s]
    :param changed: whether the choice moved to another lane this step
    :param speed_terms: what ``speed`` is made of, for ``speed_given``: per lane that limits it, the
        allowance of each kept mode (M,), the lane's desired speed and a floor
    :param modes: the modes the allowances were read from
    :param junction: the go / yield decision at the junction ahead (``planner.junction``)
    :param stop: arc length along ``path`` where a yielding ego's centre stops (inf: no stop) [m]
    """

    path: ReferencePath
    lane_id: str
    costs: dict[str, float]
    speed: float
    changed: bool
    speed_terms: tuple[tuple[np.ndarray, float, float], ...] = ()
    modes: ForecastModes | None = None
    junction: Decision | None = None
    stop: float = np.inf
    limiting: float = LaneChoiceSettings.limiting  # the chooser passes its own settings' value

    def limiting_modes(self) -> np.ndarray:
        """(M,) the modes that take more than ``limiting`` off the speed of a lane that limits the ego's (the scenario
        tree branches on the agents they belong to)."""
        if self.modes is None:
            return np.zeros(0, dtype=bool)
        limiting = np.zeros(self.modes.count, dtype=bool)
        for allowance, desired, _ in self.speed_terms:
            limiting |= allowance < desired - self.limiting
        return limiting

    def speed_given(self, keep: np.ndarray) -> float:
        """The speed the chosen lane allows if only the modes ``keep`` (M,) bool can happen (a
        scenario-tree branch): each agent's allowance is then read from its kept modes alone."""
        speed = np.inf
        for allowance, desired, floor in self.speed_terms:
            speed = min(speed, max(expected_allowance(allowance, self.modes, desired, keep), floor))
        return float(speed) if self.speed_terms else self.speed



class _ModesOnPath(NamedTuple):
    """What the lane choice reads along the target's path: the ego's arc length, the other candidates' lateral offsets,
    and the mode samples (M, S): their times, arc lengths, lateral offsets and whether they cross the path; where the
    ego's lane ends (inf: it goes on), and how many samples are the forecast's own."""

    s_ego: float
    offsets: dict
    times: np.ndarray
    s_items: np.ndarray
    e_items: np.ndarray
    crossing: np.ndarray
    entry: float
    forecast: int


class _LaneTerms(NamedTuple):
    """Per candidate lane: its allowance per mode and expected, its desired speed, route changes, blocked gap and cost."""

    mode_allowed: dict
    allowed: dict
    desired: dict
    changes: dict
    blocked: dict
    costs: dict


class LaneSelector:
    """Choose among the current lane and its neighbours by a cost, with hysteresis.

    The lane kept from the last step (the "target") competes with the lanes beside it. A lane's
    cost, in m/s, is the speed the traffic ahead in it takes away from its own desired speed
    (``min(desired_speed, speed_limit)``; read from the forecasts, see ``planner.speed_allowance``), plus
    ``route_cost`` per lane change still needed to stay on the route, plus ``dead_end_cost`` if it
    ends within ``dead_end_distance`` with nowhere to go,
    plus ``change_cost`` for a lane other than the target. A change must also be safe: no kept
    mode with probability >= ``check_probability`` may be within the required gap beside the ego
    during the forecast (``planner.gap_acceptance``), and at least ``dwell_time`` must have passed since the
    last change. If the ego is between lanes and its target turns unsafe, it returns to the lane it
    is in. When the route needs a change that traffic blocks, the speed wanted drops to what the
    blocked lane's traffic allows (at least ``route_speed_floor`` of the lane's speed), so that a
    gap opens beside the ego.

    :param settings: the costs, times and gaps above
    :param desired_speed: speed wanted where the lanes and traffic allow [m/s]
    :param horizon: planning steps; forecasts are read over them
    :param dt: step [s]
    :param vehicle_length: ego length [m]
    """

    def __init__(self, settings: LaneChoiceSettings, *, desired_speed: float, horizon: int, dt: float, vehicle_length: float,
                 junction: JunctionSettings | None = None, curve_speed: Callable[[ReferencePath, float], np.ndarray] | None = None):  # fmt: skip
        self.settings = settings
        self.desired_speed, self.horizon, self.dt = desired_speed, horizon, dt
        self.horizon_time = horizon * dt
        self.vehicle_length = vehicle_length
        self.junction = JunctionDecision(JunctionRule(junction or JunctionSettings(), yield_deceleration=settings.yield_deceleration,
                                                      ego_length=vehicle_length))  # fmt: skip
        self.curve_speed = curve_speed
        self.reset()

    def reset(self) -> None:
        self.previous: ReferencePath | None = None
        self.previous_time = -np.inf
        self.last_change = -np.inf
        self.junction.reset()

    def remember(self, path: ReferencePath, time: float) -> None:
        """Keep ``path``'s lane as the target from ``time`` on (the planner's fallback follows its own lane)."""
        self.previous, self.previous_time = path, time

    def choose(self, graph: LaneGraph, ego: np.ndarray, modes: ForecastModes, route: Sequence[RouteEdge] | None, time: float) -> LaneChoice:
        """Pick the lane to follow.

        :param graph: the scene's lanes
        :param ego: ego state [x, y, heading, speed]
        :param modes: the other agents' kept forecast modes
        :param route: the ego's route, or None to keep driving
        :param time: scene time [s], for the dwell time and to tell consecutive steps apart
        :return: the choice
        :raises PlanningError: no lane in the scene runs in the ego's direction
        """
        position, heading, speed = ego[:2], float(ego[2]), max(float(ego[3]), 0.0)
        on_route = self._route_lanes(graph, route)
        physical, target, start = self._target(graph, position, heading, on_route, route, time)
        settings = self.settings
        ahead = max(speed * self.horizon_time + settings.path_ahead, settings.min_path_ahead)
        beyond = self.junction.rule.settings.length  # a crossing conflicts up to this far past a junction's entry
        paths = {target: graph.path(start, position, ahead, settings.path_behind, route, beyond)}
        others = self._other_lanes(graph, physical, target, position, route, on_route)
        read = self._read_modes(graph, paths[target], position, others, modes)
        lanes = self._lane_terms(graph, read, target, physical, speed, modes, position, route, time)
        # The target only loses its place to a finite alternative; if everything is unsafe stay put.
        finite = {lane: c for lane, c in lanes.costs.items() if np.isfinite(c)}
        chosen = min(finite, key=finite.get) if finite else (physical if target != physical else target)
        changed = chosen != target
        if changed:
            self.last_change = time
        speed_wanted, terms = self._speed_wanted(graph, lanes, chosen, physical)
        if chosen not in paths:
            paths[chosen] = graph.path(chosen, position, ahead, settings.path_behind, route, beyond)
        self.remember(paths[chosen], time)
        # The junction ahead: go or yield, on the target's path (the one whose entry and samples were read).
        # It is decided on every step with an entry ahead, but a lane change's step follows another path, whose arc
        # lengths the stop is not in: there the decision is kept, and not applied.
        decision, stop = None, np.inf
        if np.isfinite(read.entry):
            decision = self._junction_decision(graph, paths[target], read, target, lanes.desired[target], speed, modes, time)
            if chosen != target:
                decision = None
        if decision is not None and np.isfinite(decision.stop):  # the speed that stops the ego at the entry from here
            stop = decision.stop
            speed_wanted = min(speed_wanted, float(stopping_speed(stop - read.s_ego, self.junction.rule.settings.approach_deceleration)))
        return LaneChoice(
            path=paths[chosen],
            lane_id=graph.lanes[chosen].id,
            costs={graph.lanes[lane].id: float(c) for lane, c in lanes.costs.items()},
            speed=float(speed_wanted),
            changed=changed,
            speed_terms=tuple(terms),
            modes=modes,
            junction=decision,
            stop=stop,
            limiting=self.settings.limiting,
        )

    def _read_modes(self, graph: LaneGraph, path: ReferencePath, position, others: list[int], modes: ForecastModes) -> _ModesOnPath:
        """The mode samples and the other candidate lanes read along the target's path, in one projection (the ego, the
        other candidates' nearest points, the mode samples); at a junction's entry, the samples carried on past the forecast."""
        points, times, every = self._mode_samples(modes)
        queries = np.vstack([position[None], graph.points[[graph.nearest_point(lane, position) for lane in others]], points.reshape(-1, 2)])
        s_all, lateral_all = path.project(queries)
        s_ego = s_all[:1]
        offsets = {lane: float(offset) for lane, offset in zip(others, lateral_all[1 : 1 + len(others)])}
        s_items, e_items = s_all[1 + len(others) :].reshape(points.shape[:2]), lateral_all[1 + len(others) :].reshape(points.shape[:2])
        crossing = self._crossing(points, s_items, every)
        entry = path.lane_end(float(s_ego[0]))
        forecast = len(times)  # samples after these carry the modes on (JunctionSettings.entry_lookahead), for the wait at an entry only
        if np.isfinite(entry) and forecast >= 2 and modes.count:
            extra, extra_times = self._lookahead(points, times, every)
            s_extra, e_extra = (x.reshape(extra.shape[:2]) for x in path.project(extra.reshape(-1, 2)))
            extra_crossing = self._crossing(np.concatenate([points[:, -1:], extra], axis=1), np.concatenate([s_items[:, -1:], s_extra], axis=1), every)
            times = np.concatenate([times, extra_times])
            s_items, e_items = np.concatenate([s_items, s_extra], axis=1), np.concatenate([e_items, e_extra], axis=1)
            crossing = np.concatenate([crossing, extra_crossing[:, 1:]], axis=1)
        return _ModesOnPath(s_ego[0], offsets, times, s_items, e_items, crossing, entry, forecast)

    def _lane_terms(self, graph: LaneGraph, read: _ModesOnPath, target: int, physical: int, speed: float, modes: ForecastModes, position,
                    route, time: float) -> _LaneTerms:  # fmt: skip
        """Each candidate lane's speed allowance (per mode and expected), route changes, gap safety and cost."""
        settings = self.settings
        lanes = _LaneTerms({}, {}, {}, {}, {}, {})
        for lane, offset in {target: 0.0, **read.offsets}.items():
            limit = graph.lanes[lane].speed_limit or np.inf
            lane_desired = min(self.desired_speed, limit)
            lateral = np.abs(read.e_items - offset)
            # A lane change needs the gap free of anything that overlaps the lane (by over 0.5 m);
            # the speed only yields to what is in it (centre inside), else a car alongside whose
            # modes drift a metre towards the line would hold the ego beside it.
            in_lane = lateral < 0.5 * graph.width[lane] + 0.5 * modes.size[:, 1, None] - 0.5
            occupied = lateral < 0.5 * graph.width[lane]
            lanes.mode_allowed[lane] = speed_allowed(read.s_items, occupied, read.crossing, read.times, s_ego=read.s_ego, speed=speed,
                                                     lane_desired=lane_desired, modes=modes, settings=settings,
                                                     vehicle_length=self.vehicle_length, entry=read.entry, forecast=read.forecast)  # fmt: skip
            lanes.desired[lane] = lane_desired
            lanes.allowed[lane] = expected_allowance(lanes.mode_allowed[lane], modes, lane_desired)
            lanes.changes[lane] = self._route_changes(graph, lane, route)
            needs_gap = lane != target or lane != physical
            f = read.forecast
            lanes.blocked[lane] = needs_gap and not gap_is_safe(read.s_items[:, :f], in_lane[:, :f], read.times[:f], s_ego=read.s_ego, speed=speed,
                                                                modes=modes, settings=settings, vehicle_length=self.vehicle_length, dt=self.dt)  # fmt: skip
            lanes.costs[lane] = self._cost(graph, lane, lane_desired - lanes.allowed[lane], lanes.changes[lane], lanes.blocked[lane], position, route,
                                           is_target=lane == target, time=time, target_cost=lanes.costs.get(target, 0.0))  # fmt: skip
        return lanes

    def _speed_wanted(self, graph: LaneGraph, lanes: _LaneTerms, chosen: int, physical: int) -> tuple[float, list]:
        """The speed the chosen lane allows, and what it is made of (``LaneChoice.speed_terms``)."""
        speed_wanted = lanes.allowed[chosen]
        terms = [(lanes.mode_allowed[chosen], lanes.desired[chosen], -np.inf)]
        if chosen != physical:  # until it has left its lane, the ego keeps behind that lane's traffic too
            speed_wanted = min(speed_wanted, lanes.allowed[physical])
            terms.append((lanes.mode_allowed[physical], lanes.desired[physical], -np.inf))
        # The route needs a lane change that traffic blocks: adapt to that lane's traffic so a gap
        # opens beside the ego (but do not crawl for it).
        for lane in lanes.costs:
            if lanes.changes[lane] < lanes.changes[chosen] and lanes.blocked[lane]:
                floor = self.settings.route_speed_floor * min(self.desired_speed, graph.lanes[chosen].speed_limit or np.inf)
                speed_wanted = min(speed_wanted, max(lanes.allowed[lane], floor))
                terms.append((lanes.mode_allowed[lane], lanes.desired[lane], floor))
        return speed_wanted, terms

    def _junction_decision(self, graph: LaneGraph, path: ReferencePath, read: _ModesOnPath, target: int, desired: float, speed: float,
                           modes: ForecastModes, time: float) -> Decision:  # fmt: skip
        """The go / yield decision at the junction the target's lane ends in, on the speeds its path can be driven at."""
        settings = self.junction.rule.settings
        conflicts = find_conflicts(read.s_items, read.e_items, read.crossing, read.times, graph.width[target], read.entry, modes,
                                   self.settings.check_probability, settings.length)  # fmt: skip
        cap = np.minimum(path.speed_limit, desired)
        if self.curve_speed is not None:
            cap = np.minimum(cap, self.curve_speed(path, speed))
        profile = SpeedProfile.along(path.arc, cap, s_ego=float(read.s_ego), speed=speed, acceleration=settings.go_acceleration)
        approach = Approach(path.lane_at(float(read.s_ego)), read.entry, float(read.s_ego), speed, profile, conflicts)
        return self.junction.decide(approach, time)

    def _target(self, graph: LaneGraph, position, heading: float, on_route: set[int], route, time: float) -> tuple[int, int, int]:
        """The lane the ego is in, the lane kept from the last step, and the lane its path starts in."""
        physical = graph.locate(position, heading, on_route)
        if physical is None:
            raise PlanningError("no lane in the scene runs in the ego's direction")
        target = start = physical
        if self.previous is not None and continues(time, self.previous_time, self.settings.consecutive):
            # Keep the lane chosen last step: the lane its path follows where the ego is now.
            s_prev, _ = self.previous.project(position[None])
            kept = graph.index(self.previous.lane_at(float(s_prev[0])))
            if kept is None:  # that lane left the scene: the lane under the old path
                point, _, prev_heading = self.previous.sample(s_prev)
                kept = graph.locate(point[0], float(prev_heading[0]), on_route)
            target = physical if kept is None else kept
            # Start the new path where the old one was path_behind back, so a chord that joins
            # the previous lane to the target (a roundabout entry or exit) stays in it.
            start = graph.index(self.previous.lane_at(float(s_prev[0]) - self.settings.path_behind))
        if start is None or start == target or graph.successor(start, route) != target:
            start = target
        return physical, target, start

    def _other_lanes(self, graph: LaneGraph, physical: int, target: int, position, route, on_route) -> list[int]:
        """The lanes that compete with the target: its neighbours (on the route, if it has one) and the lane the ego is in.

        In the middle of a lane change (the target beside the lane the ego is still in) only that
        lane competes: one change at a time, finished or aborted, never a second one onto the
        target's far neighbour before the ego has left its lane.
        """
        if physical != target and target in graph.neighbours(physical, position).values():
            return [physical]
        others = []
        for lane in graph.neighbours(target, position).values():
            if route and on_route and lane not in on_route and target in on_route:
                continue  # with a route, never leave it for a lane off it (a wrong exit)
            others.append(lane)
        if physical != target and physical not in others:
            others.append(physical)
        return others

    def _cost(self, graph, lane: int, speed_lost: float, changes: float, blocked: bool, position, route, *, is_target: bool, time: float,
              target_cost: float) -> float:  # fmt: skip
        """A lane's cost in m/s: speed lost to traffic (a lower limit is a rule, not a cost), route and dead-end costs, the change."""
        s = self.settings
        cost = speed_lost + s.route_cost * changes
        if self._lane_left(graph, lane, position, route) < s.dead_end_distance:
            cost += s.dead_end_cost
        if blocked:
            cost = np.inf
        if not is_target:
            cost += s.change_cost
            if time - self.last_change < s.dwell_time and np.isfinite(target_cost):
                cost = np.inf
        return cost

    @staticmethod
    def _route_lanes(graph: LaneGraph, route: Sequence[RouteEdge] | None) -> set[int]:
        if not route:
            return set()
        edges = {(e.start, e.end): e.lanes for e in route}
        return {
            k
            for k, p in enumerate(graph.parsed)
            if p is not None and p[:2] in edges and (edges[p[:2]] is None or p[2] in edges[p[:2]])
        }

    @staticmethod
    def _route_changes(graph: LaneGraph, lane: int, route: Sequence[RouteEdge] | None) -> float:
        """Lane changes still needed from ``lane`` to stay on the route (2 when off it)."""
        parsed = graph.parsed[lane]
        if not route or parsed is None:
            return 0.0
        edge = next((e for e in route if (e.start, e.end) == parsed[:2]), None)
        if edge is None:
            return 2.0
        if edge.lanes is None:
            return 0.0
        return float(min(abs(parsed[2] - j) for j in edge.lanes))

    def _lane_left(self, graph: LaneGraph, lane: int, position: np.ndarray, route: Sequence[RouteEdge] | None) -> float:
        """Distance from ``position`` to where ``lane`` and its successors end, up to ``dead_end_distance``."""
        arc = graph.arcs[lane]
        nearest = graph.nearest_point(lane, position) - int(graph.first_point[lane])
        left = float(arc[-1] - arc[nearest])
        seen = {lane}
        while left < self.settings.dead_end_distance:
            nxt = graph.successor(lane, route)
            if nxt is None or nxt in seen:
                return left
            seen.add(nxt)
            lane = nxt
            left += float(graph.arcs[lane][-1])
        return left

    def _mode_samples(self, modes: ForecastModes) -> tuple[np.ndarray, np.ndarray, int]:
        """Every mode's position now and every ``sample_every`` of the forecast: (M, S, 2), the times (S,), steps between samples."""
        every = max(1, int(round(self.settings.sample_every / self.dt)))
        steps = np.arange(0, self.horizon + 1, every)
        steps = steps[steps <= modes.positions.shape[1]]
        points = np.concatenate([modes.start[:, None], modes.positions[:, steps[1:] - 1]], axis=1)
        return points, steps * self.dt, every

    def _lookahead(self, points: np.ndarray, times: np.ndarray, every: int) -> tuple[np.ndarray, np.ndarray]:
        """The mode samples (M, S, 2) carried on at their last velocity for ``entry_lookahead``: (M, E, 2) and the times (E,)."""
        extra = np.arange(1, int(round(self.junction.rule.settings.entry_lookahead / (every * self.dt))) + 1) * every * self.dt
        velocity = (points[:, -1] - points[:, -2]) / (times[-1] - times[-2])
        return points[:, -1:] + velocity[:, None] * extra[None, :, None], times[-1] + extra

    def _crossing(self, points: np.ndarray, s: np.ndarray, every: int) -> np.ndarray:
        """(M, S) whether a mode sample moves across the path: faster than ``crossing_speed``, more than ``crossing_angle`` off it."""
        if points.shape[1] < 2:  # a horizon shorter than one sample: nothing to tell a crossing by
            return np.zeros(s.shape, bool)
        travel = np.linalg.norm(np.gradient(points, axis=1), axis=2)
        settings = self.settings
        return (travel > settings.crossing_speed * every * self.dt) & (np.gradient(s, axis=1) < np.cos(settings.crossing_angle) * travel)
