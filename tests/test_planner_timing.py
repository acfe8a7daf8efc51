"""When a planning step continues the last one."""

from planner.timing import continues


def test_a_step_continues_the_last_only_later_and_within_the_gap():
    assert continues(1.1, 1.0, 0.15)
    assert not continues(1.3, 1.0, 0.15)  # a gap too long: nothing worth keeping
    assert not continues(1.0, 1.0, 0.15) and not continues(0.0, 1.0, 0.15)  # the same step, or a new episode
