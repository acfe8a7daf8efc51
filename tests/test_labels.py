"""The video's label placement and path clipping: pure geometry, no env."""

import itertools

import numpy as np

from tnt_plan.evaluate.report.labels import Label, clip_polyline, leader, overlaps, place_labels

BOUNDS = (0.0, 0.0, 400.0, 200.0)


def tag(x, y, priority=0.5, size=(28.0, 12.0)):
    """A probability tag wanted just right of its anchor, as the video places them."""
    return Label((x, y), size, (6.0, -size[1] / 2), priority)


def test_crowded_labels_are_placed_without_overlapping_and_inside_the_frame():
    rng = np.random.default_rng(0)
    # 30 tags whose anchors lie within 40 x 20 px (six cars' modes ending together), ids above them, and two
    # tags at the frame's right edge.
    labels = [tag(x, y, p) for (x, y), p in zip(rng.uniform([180, 90], [220, 110], (30, 2)), rng.uniform(0, 1, 30))]
    labels += [Label((200.0 + 5 * i, 100.0), (10.0, 11.0), (-5.0, -17.0), 2.0) for i in range(4)]
    labels += [tag(399.0, 50.0), tag(399.0, 52.0)]
    boxes = place_labels(labels, BOUNDS)
    placed = [b for b in boxes if b is not None]
    assert len(placed) >= 0.8 * len(labels), "room for most within reach"
    assert all(box is not None for label, box in zip(labels, boxes) if label.priority >= 2), "the ids, placed first"
    for a, b in itertools.combinations(placed, 2):
        assert not overlaps(a, b), (a, b)
    for left, top, right, bottom in placed:
        assert left >= 0 and top >= 0 and right <= 400 and bottom <= 200
        assert right - left > 0 and bottom - top > 0


def test_a_label_with_room_sits_where_it_wants_and_others_move_the_least():
    alone = tag(50, 50)
    assert place_labels([alone], BOUNDS) == [alone.wanted]
    # Two tags on one anchor: the likelier keeps the spot, the other moves just clear of it (a leader line's job).
    likely, unlikely = tag(100, 100, 0.9), tag(100, 100, 0.1)
    first, second = place_labels([unlikely, likely], BOUNDS)
    assert second == likely.wanted and not overlaps(first, second)
    assert np.hypot(first[0] - unlikely.wanted[0], first[1] - unlikely.wanted[1]) <= 20
    assert leader((100, 100), first) != (100, 100)


def test_when_space_runs_out_the_least_likely_are_dropped_and_obstacles_stay_clear():
    small = (0.0, 0.0, 80.0, 40.0)
    labels = [tag(20, 20, p) for p in (0.3, 0.05, 0.9, 0.1, 0.6, 0.02, 0.4, 0.2)]
    boxes = place_labels(labels, small)
    kept = [label.priority for label, box in zip(labels, boxes) if box is not None]
    dropped = [label.priority for label, box in zip(labels, boxes) if box is None]
    assert kept and dropped and min(kept) > max(dropped)
    obstacle = (20.0, 10.0, 60.0, 30.0)
    (box,) = place_labels([tag(20, 20)], BOUNDS, [obstacle])
    assert not overlaps(box, obstacle)


def test_a_path_is_cut_at_the_border_and_not_joined_across_it():
    bounds = (0.0, 0.0, 100.0, 50.0)
    assert clip_polyline([(10, 10), (50, 10)], bounds) == [[(10.0, 10.0), (50.0, 10.0)]]
    assert clip_polyline([(50, 10), (150, 10)], bounds) == [[(50.0, 10.0), (100.0, 10.0)]]
    # Out of the view and back in: two pieces, each ending at the border.
    runs = clip_polyline([(50, 25), (50, -50), (80, -50), (80, 25)], bounds)
    assert runs == [[(50.0, 25.0), (50.0, 0.0)], [(80.0, 0.0), (80.0, 25.0)]]
    # Wholly outside, even passing by a corner: nothing.
    assert clip_polyline([(-500, -10), (-20, -10), (200, -30)], bounds) == []
    assert clip_polyline([(120, 60)], bounds) == []


def test_no_label_covers_another_labels_anchor():
    # Six modes ending 10 px apart along a lane: each tag, wanted right of its end, would cover the next end.
    labels = [tag(100 + 10 * i, 100, 1 - i / 10) for i in range(6)]
    boxes = place_labels(labels, BOUNDS)
    for box in boxes:
        for label in labels:
            x, y = label.anchor
            assert not (box[0] < x < box[2] and box[1] < y < box[3]), (box, label.anchor)
