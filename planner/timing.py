"""When a planning step continues the last one: the rule the planner's warm start, the lane choice's memory and the
junction decision's memory share."""

from __future__ import annotations


def continues(time: float, last: float, within: float) -> bool:
    """Whether a step at ``time`` continues one at ``last``: later, by at most ``within`` [s]. Time going back is a new
    episode; a longer gap leaves nothing worth keeping."""
    return 0.0 < time - last <= within
