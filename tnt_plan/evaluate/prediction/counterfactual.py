"""The counterfactual of the conditioned live view (``conditioning``): at an instant where highway-env's IDM ego entered
a junction, a fork of the run in which it stops before the entry instead.

**The junction and its entry.** A junction lane is, at the intersection, a lane leaving an inner node (``ir*`` to
``il*``: the turns and the straight through the crossing); at the roundabout, a lane of the ring (both its nodes among
``RING_NODES``). The ego enters the junction within T steps of an instant if its lane (``vehicle.lane_index``, recorded
after every step) is not a junction lane then and is one at some step of the next T. The lane it was on at the step
before that is the approach lane, and the entry is the approach lane's end (``lane.position(lane.length, 0)``: where
it meets the junction, the stop line of the intersection, the yield line of the ring).

**How the ego stops.** The fork's ego keeps highway-env's IDM steering (lane following, its route) and its IDM
acceleration is overridden every simulation step by -b, b = v^2 / (2 d) with d the distance along its lanes from its
centre to the stop point (``stop_margin`` before the entry, plus half its length: its front stops ``stop_margin``
short), recomputed every step (so constant in continuous time, corrected for the Euler step), floored at
``min_deceleration`` and capped at ``max_deceleration``, never more than brings it to rest within the step (no
reversing), and never less braking than IDM itself asks for (its leader). An instant where even the cap cannot keep
the ego's front out of the junction (v^2 / (2 cap) beyond it) gives no counterfactual (``skipped_cannot_stop``).

A fork is a deep copy of the env, whose RNG is copied with it, so that a fork driven as the real env was reproduces
its future (``replay_error``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from tnt_plan.highway import EGO_ID, SceneRecorder

RING_NODES = frozenset(("se", "ex", "ee", "nx", "ne", "wx", "we", "sx"))  # highway-env's roundabout ring
JUNCTION_SCENARIOS = ("intersection", "roundabout")
SKIPS = ("cannot_stop", "no_route")  # why a junction instant gave no counterfactual


@dataclass(frozen=True)
class CounterfactualSettings:
    """How the counterfactual ego stops before the junction, and what counts as a future it changed.

    :param stop_margin: m between the ego's front and the entry where it stops: a couple of metres, as a driver stops
        short of a stop line
    :param min_deceleration: m/s^2, the least braking: an ego far from the entry and slow still visibly stops within
        the horizon rather than creeping to the line over 3 s
    :param max_deceleration: m/s^2, the most braking: highway-env's own drivers' (``IDMVehicle.ACC_MAX``) and the
        ego's action range (``EGO_ACCELERATION_RANGE``)
    :param changed_threshold: m; an agent whose counterfactual endpoint lies further than this from its real one
        reacted to the ego's stop
    :param replay: also drive a second fork unchanged and measure how far it strays from the recorded futures
        (``replay_error``: 0 when the fork is faithful)
    """

    stop_margin: float = 2.0
    min_deceleration: float = 1.0
    max_deceleration: float = 6.0
    changed_threshold: float = 1.0
    replay: bool = True

    def __post_init__(self) -> None:
        for name in ("stop_margin", "min_deceleration", "max_deceleration", "changed_threshold"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be non-negative and finite, got {value}")
        if self.min_deceleration > self.max_deceleration or self.max_deceleration <= 0:
            raise ValueError(f"need 0 < min_deceleration <= max_deceleration, got {self.min_deceleration} and {self.max_deceleration}")


def is_junction_lane(scenario: str, lane_index: tuple) -> bool:
    """Whether ``lane_index`` (highway-env's (from, to, i)) lies in the scenario's junction: the intersection's
    crossing (from an inner node ``ir*``), the roundabout's ring; no lane of any other scenario."""
    start, end = lane_index[0], lane_index[1]
    if scenario == "intersection":
        return start.startswith("ir")
    if scenario == "roundabout":
        return start in RING_NODES and end in RING_NODES
    return False


def junction_entry(scenario: str, lanes: list[tuple], step: int, horizon: int) -> tuple[tuple, int] | None:
    """Whether the ego, off the junction at ``step``, enters it within ``horizon`` steps.

    :param lanes: the ego's lane index at every recorded step
    :return: (the approach lane: the ego's lane at the step before it first is on a junction lane, steps until then), or None
    """
    if step >= len(lanes) or is_junction_lane(scenario, lanes[step]):
        return None
    for k in range(1, horizon + 1):
        if step + k >= len(lanes):
            return None
        if is_junction_lane(scenario, lanes[step + k]):
            return lanes[step + k - 1], k
    return None


def approach_chain(network, lane_index: tuple, approach: tuple) -> list[tuple]:
    """The lanes from ``lane_index`` to ``approach`` along the road network (both included)."""
    if lane_index == approach:
        return [lane_index]
    if lane_index[1] == approach[0]:
        return [lane_index, approach]
    path = network.shortest_path(lane_index[1], approach[0])
    if not path:
        raise ValueError(f"no road from lane {lane_index} to the approach lane {approach}")
    return [lane_index, *[(a, b, 0) for a, b in zip(path[:-1], path[1:])], approach]


def distance_to_entry(network, chain: list[tuple], position: np.ndarray) -> float:
    """Metres along ``chain``'s lanes from ``position`` to the end of its last lane (the entry); negative past it.
    The lane ``position`` is on is the chain's lane nearest it (``AbstractLane.distance``)."""
    lanes = [network.get_lane(index) for index in chain]
    nearest = int(np.argmin([lane.distance(position) for lane in lanes]))
    s = lanes[nearest].local_coordinates(position)[0]
    return float(lanes[nearest].length - s + sum(lane.length for lane in lanes[nearest + 1 :]))


class StopBeforeEntry:
    """Make a highway-env IDM vehicle stop before a junction entry: installed as its ``act``, it calls IDM's own (for
    the steering and IDM's acceleration) and then brakes at b = v^2 / (2 d) to the stop point (module docstring).

    :param vehicle: the (forked) ego; :param chain: ``approach_chain`` from its lane to the approach lane
    :param frequency: the simulation frequency [Hz], for the no-reversing bound
    """

    def __init__(self, vehicle, chain: list[tuple], settings: CounterfactualSettings, frequency: float):
        self.vehicle, self.chain, self.settings, self.dt = vehicle, chain, settings, 1.0 / frequency
        self.network = vehicle.road.network
        self.offset = settings.stop_margin + vehicle.LENGTH / 2  # the centre's stop point, before the entry
        self.act = type(vehicle).act  # IDM's own
        self.decelerations: list[float] = []

    def to_stop(self) -> float:
        """m from the ego's centre to its stop point along its lanes."""
        return distance_to_entry(self.network, self.chain, self.vehicle.position) - self.offset

    def deceleration(self) -> float:
        """b [m/s^2] now, before the cap on reversing."""
        v, d = max(self.vehicle.speed, 0.0), self.to_stop()
        wanted = v * v / (2.0 * d) if d > 1e-6 else np.inf
        return float(np.clip(wanted, self.settings.min_deceleration, self.settings.max_deceleration))

    def __call__(self, action=None) -> None:
        vehicle = self.vehicle
        self.act(vehicle, action)
        if vehicle.crashed:
            return
        b = min(self.deceleration(), max(vehicle.speed, 0.0) / self.dt)  # at rest within the step at most
        vehicle.action["acceleration"] = float(min(vehicle.action["acceleration"], -b))
        self.decelerations.append(b)

    def install(self) -> StopBeforeEntry:
        self.vehicle.act = self  # road.act() and the action type call vehicle.act()
        return self


def fork(env, vehicles: dict[int, object]) -> tuple[object, dict[int, object]]:
    """A copy of ``env`` to simulate on (its highway-env env: gymnasium's wrappers only check the calls), and its copies
    of ``vehicles`` ({agent id: vehicle of env}).

    One ``copy.deepcopy`` of both, so the copies keep their identities and links (each vehicle's road, the env's and
    the road's RNG, the ego); the road network, static, is shared, as the oracle shares it."""
    base = env.unwrapped
    network = base.road.network
    ids = list(vehicles)
    copied_env, copied = copy.deepcopy((base, [vehicles[a] for a in ids]), memo={id(network): network})
    return copied_env, dict(zip(ids, copied))


def simulate(env, vehicles: dict[int, object], steps: int) -> dict[int, np.ndarray]:
    """Step ``env`` ``steps`` times (the ego is IDM-driven: the action is ignored) and return each vehicle's (steps, 2)
    positions, NaN at the steps where it was no longer on the road."""
    paths = {a: np.full((steps, 2), np.nan) for a in vehicles}
    for t in range(steps):
        env.step(np.zeros(2, dtype=np.float32))  # an array per step: the info returns it (see datagen.simulate_episode)
        present = {id(v) for v in env.unwrapped.road.vehicles}
        for agent, vehicle in vehicles.items():
            if id(vehicle) in present:
                paths[agent][t] = vehicle.position
    return paths


@dataclass
class Counterfactual:
    """The forked future of one scored instant where the real ego entered the junction.

    :param step: the instant; :param entry_in: steps until the real ego was first on a junction lane
    :param approach: the lane it entered from; :param entry: (2,) the approach lane's end
    :param to_stop: m from the ego's centre to its stop point at the fork; :param deceleration: b there [m/s^2]
    :param ego: (T, 2) the counterfactual ego's positions (the plan); :param agents: {agent: (T, 2)} the others'
        counterfactual futures, NaN where one left the road
    :param short_of_entry: m from the ego's front to the entry at the horizon's end, along its lanes (negative: it entered)
    :param replay_error: m, the unchanged fork's largest deviation from the recorded futures (None: not replayed)
    """

    step: int
    entry_in: int
    approach: tuple
    entry: np.ndarray
    to_stop: float
    deceleration: float
    ego: np.ndarray
    agents: dict[int, np.ndarray]
    short_of_entry: float
    replay_error: float | None = None


def counterfactual_stop(scenario: str, copy_env, copies: dict[int, object], lanes: list[tuple], step: int, horizon: int,
                        settings: CounterfactualSettings) -> Counterfactual | str | None:  # fmt: skip
    """Drive a fork (``fork``) of the instant ``step`` with its ego stopping before the junction it really entered.

    :param lanes: the real ego's lane at every recorded step (``junction_entry``)
    :return: the counterfactual; None if the real ego did not enter the junction within ``horizon`` steps; else why
        there is none (``SKIPS``): "cannot_stop" if its front would cross the entry even at ``max_deceleration``,
        "no_route" if no road leads from the lane it is on to the approach lane (highway-env's closest lane, near a node)
    """
    entry = junction_entry(scenario, lanes, step, horizon)
    if entry is None:
        return None
    approach, entry_in = entry
    ego = copies[EGO_ID]
    network = ego.road.network
    try:
        chain = approach_chain(network, tuple(ego.lane_index), tuple(approach))
    except ValueError:
        return "no_route"
    frequency = float(copy_env.unwrapped.config["simulation_frequency"])
    stopper = StopBeforeEntry(ego, chain, settings, frequency)
    front_to_entry = distance_to_entry(network, chain, ego.position) - ego.LENGTH / 2
    if max(ego.speed, 0.0) ** 2 / (2 * settings.max_deceleration) > front_to_entry:
        return "cannot_stop"
    to_stop, deceleration = stopper.to_stop(), stopper.deceleration()
    stopper.install()
    paths = simulate(copy_env, copies, horizon)
    approach_lane = network.get_lane(approach)
    plan = paths.pop(EGO_ID)
    return Counterfactual(
        step=step, entry_in=entry_in, approach=tuple(approach), entry=np.asarray(approach_lane.position(approach_lane.length, 0.0)),
        to_stop=to_stop, deceleration=deceleration, ego=plan, agents=paths,
        short_of_entry=distance_to_entry(network, chain, plan[-1]) - ego.LENGTH / 2,
    )  # fmt: skip


def replay_error(replayed: dict[int, np.ndarray], recorder: SceneRecorder, step: int) -> float | None:
    """The largest distance [m] between a fork's unchanged futures and the recorded ones, over the agents and steps both
    have (None: none)."""
    worst = None
    for agent, path in replayed.items():
        horizon = min(len(path), recorder.step - step)
        if horizon < 1:
            continue
        _, states, valid, _ = recorder.tracks([agent], step + 1, step + 1 + horizon)
        both = valid[0] & np.isfinite(path[:horizon]).all(axis=1)
        missing = valid[0] != np.isfinite(path[:horizon]).all(axis=1)
        if missing.any():
            return float("inf")  # one left the road in one future and not in the other
        if both.any():
            error = float(np.linalg.norm(path[:horizon][both] - states[0, both, :2], axis=1).max())
            worst = error if worst is None else max(worst, error)
    return worst
