"""What a closed-loop episode must achieve, per scenario: where its ego is going (``GOALS``), when it has arrived, and
what "completed" means (``completed``). The one place that says it; ``drive-report`` prints it above its table."""

from __future__ import annotations

from dataclasses import dataclass

from highway_env.envs.exit_env import ExitEnv


def reached_exit(env) -> bool:
    """Exit scenario: the ego is on the exit lane or the ramp (highway-env's ``ExitEnv._is_success``, on the lane the
    ego is on for every policy: highway-env's own test takes an IDM ego's target lane, where it is only heading)."""
    unwrapped = env.unwrapped
    if not isinstance(unwrapped, ExitEnv):
        return False
    lane = unwrapped.vehicle.lane_index
    return lane == ("1", "2", unwrapped.config["lanes_count"]) or lane == ("2", "exit", 0)


def _intersection_arrived(env) -> bool:
    """highway-env's ``has_arrived`` (25 m down an exit lane, where it ends the episode), by the ego's own destination."""
    unwrapped = env.unwrapped
    ego = unwrapped.vehicle
    return bool(unwrapped.has_arrived(ego)) and ego.lane_index[1] == unwrapped.ego_destination


MERGE_END = 370.0  # m: highway-env's MergeEnv ends the episode once the ego is past x = 370 m ("the access ramp has been passed")
ROUNDABOUT_EXIT = {("nx", "nxs"), ("nxs", "nxr")}  # the north exit's lanes, out of the ring, to the ego's destination nxr


@dataclass(frozen=True)
class Goal:
    """Where a scenario's ego is going: ``arrived`` says it in words (``drive-report`` prints it), ``test(env)`` checks it."""

    arrived: str
    test: object  # (env) -> bool, after a step


# What "arrived" and "completed" mean, per scenario: the one place that says it. A scenario with a goal counts an
# episode completed when the ego arrived before the time limit; one without counts it completed when it ran to the
# time limit; neither after a collision or leaving the road. Every episode reports ``arrived`` (None without a goal)
# and ``time_to_arrive``.
GOALS: dict[str, Goal | None] = {
    "highway": None,
    "merge": Goal(f"past the merge, x > {MERGE_END:.0f} m (highway-env ends the episode there)",
                  lambda env: env.unwrapped.vehicle.position[0] > MERGE_END),
    "roundabout": Goal("out of the ring by the north exit, its destination (lane nx-nxs or nxs-nxr)",
                       lambda env: env.unwrapped.vehicle.lane_index[:2] in ROUNDABOUT_EXIT),
    "intersection": Goal("25 m down its destination's exit lane (highway-env's has_arrived; it ends the episode there)", _intersection_arrived),
    "exit": Goal("on the exit lane or the ramp (highway-env's success test, on the lane the ego is on)", reached_exit),
    # highway-env's 10 s end before the turn is driven: no ego, IDM or MPC, was past it (lane c-d) in time.
    "u-turn": None,
}  # fmt: skip
COMPLETED_WITH_GOAL = "arrived before the time limit, without a collision or leaving the road"
COMPLETED_WITHOUT_GOAL = "ran to the time limit without a collision or leaving the road"


def completed_means(scenario: str) -> str:
    """What ``completed`` means for ``scenario``, in words (``GOALS``)."""
    return COMPLETED_WITH_GOAL if GOALS[scenario] is not None else COMPLETED_WITHOUT_GOAL


def completed(scenario: str, *, crashed: bool, off_road: bool, timed_out: bool, arrived: bool | None) -> bool:
    """The episode did what ``scenario`` asks (``GOALS``): arrived, where it has a goal, or else ran to the time limit
    (``timed_out``: the time or step limit ended it); never after a collision or leaving the road."""
    if crashed or off_road:
        return False
    return bool(arrived) if GOALS[scenario] is not None else timed_out
