"""Where the video's text labels go: beside their anchors, overlapping no other label, inside the frame.

``Tags`` collects a frame's labels as it is drawn and places and draws them together last. Greedy: labels
are placed most important first; each takes the free spot nearest the one it wants, among spots a few
pixels apart within ``reach`` of it, and is dropped only when none is free. A label placed away from where
it wants to be gets a leader line to its anchor (``leader``). ``clip_polyline`` cuts a drawn path at the
frame's border, so that what lies outside the view draws nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Box = tuple[float, float, float, float]  # left, top, right, bottom, in pixels


@dataclass(frozen=True)
class Label:
    """A label to place: its box's size, the point it names, and where its box wants to be.

    :param anchor: (x, y) the point the label names
    :param size: (width, height) of its box
    :param offset: (dx, dy) of the wanted box's top left from the anchor
    :param priority: the higher, the earlier placed; the lowest are dropped first when space runs out
    """

    anchor: tuple[float, float]
    size: tuple[float, float]
    offset: tuple[float, float]
    priority: float

    @property
    def wanted(self) -> Box:
        left, top = self.anchor[0] + self.offset[0], self.anchor[1] + self.offset[1]
        return left, top, left + self.size[0], top + self.size[1]


class Tags:
    """A frame's text labels, collected as it is drawn (``tag``) and placed and drawn together last (``draw_tags``),
    so that none covers another, an ``obstacles`` box or a label's anchor. ``draw``: PIL's, on an RGBA overlay."""

    def __init__(self, draw, bounds: Box):
        self.draw, self.bounds = draw, bounds
        self.tags: list[tuple[Label, str, dict]] = []
        self.obstacles: list[Box] = []

    def inside(self, point) -> bool:
        return self.bounds[0] <= point[0] <= self.bounds[2] and self.bounds[1] <= point[1] <= self.bounds[3]

    def tag(self, anchor, text: str, priority: float, font, *, colour=(255, 255, 255), stroke=None, background=None,
            above: bool = False) -> None:
        """A label for ``anchor``: wanted just right of it, or centred ``above`` it; white-boxed (``background``) or
        outlined (``stroke``); placed with every other by ``draw_tags``."""
        if not self.inside(anchor):
            return
        width = 2 if stroke else 0
        pad = (2, 1) if background else (0, 0)
        left, top, right, bottom = self.draw.textbbox((0, 0), text, font=font, anchor="lt", stroke_width=width)
        w, h = right - left + 2 * pad[0], bottom - top + 2 * pad[1]
        offset = (-w / 2, -6 - h) if above else (6, -h / 2)
        style = dict(font=font, colour=colour, stroke=stroke, width=width, background=background, origin=(pad[0] - left, pad[1] - top))
        self.tags.append((Label(tuple(map(float, anchor)), (w, h), offset, priority), text, style))

    def draw_tags(self) -> None:
        """Every label where ``place_labels`` puts it, none over another or the plan's dots; a thin leader line to
        its anchor where it had to move; the least important dropped where no spot is free."""
        boxes = place_labels([label for label, _, _ in self.tags], self.bounds, self.obstacles)
        shown = [(label, text, style, box) for (label, text, style), box in zip(self.tags, boxes) if box is not None]
        for label, _, style, box in shown:  # the leaders first: no label's text is crossed by another's leader
            if max(abs(a - b) for a, b in zip(box, label.wanted)) > 1:
                line = style["stroke"] or style["colour"]
                self.draw.line((label.anchor, leader(label.anchor, box)), fill=(*line, 255), width=1)
        for label, text, style, box in shown:
            if style["background"] is not None:
                self.draw.rectangle(box, fill=style["background"])
            origin = (box[0] + style["origin"][0], box[1] + style["origin"][1])
            self.draw.text(origin, text, fill=(*style["colour"], 255), font=style["font"], anchor="lt", stroke_width=style["width"],
                           stroke_fill=None if style["stroke"] is None else (*style["stroke"], 255))  # fmt: skip


def place_labels(labels: list[Label], bounds: Box, obstacles: list[Box] = (), reach: float = 60.0, step: float = 3.0,
                 gap: float = 2.0) -> list[Box | None]:
    """Each label's box (None: dropped), in the order given: no two boxes come closer than ``gap``, none
    overlaps an obstacle or covers a label's anchor, and each lies inside ``bounds``. A label's spots are tried
    nearest its wanted box first."""
    # Spots: shifts of the wanted box on a grid, nearest first (ties: vertical moves before horizontal ones, which
    # keep a label level with its anchor).
    ticks = np.arange(-reach, reach + step / 2, step)
    dx, dy = (grid.ravel() for grid in np.meshgrid(ticks, ticks))
    near = np.hypot(dx, dy) <= reach
    dx, dy = dx[near], dy[near]
    order = np.lexsort((np.abs(dx), np.hypot(dx, dy)))
    shifts = np.stack([dx[order], dy[order]], axis=1)

    # An anchor covered by another label would hide where that label points.
    anchors = [(x - 1, y - 1, x + 1, y + 1) for x, y in (label.anchor for label in labels)]
    placed = np.array([*obstacles, *anchors], dtype=float).reshape(-1, 4)
    boxes: list[Box | None] = [None] * len(labels)
    for index in sorted(range(len(labels)), key=lambda i: -labels[i].priority):
        left, top, right, bottom = _inside(labels[index].wanted, bounds)
        spots = np.array([left, top, right, bottom]) + np.concatenate([shifts, shifts], axis=1)
        within = (spots[:, 0] >= bounds[0]) & (spots[:, 1] >= bounds[1]) & (spots[:, 2] <= bounds[2]) & (spots[:, 3] <= bounds[3])
        spots = spots[within]
        clash = ((spots[:, None, 0] < placed[None, :, 2] + gap) & (spots[:, None, 2] + gap > placed[None, :, 0])
                 & (spots[:, None, 1] < placed[None, :, 3] + gap) & (spots[:, None, 3] + gap > placed[None, :, 1])).any(axis=1)  # fmt: skip
        free = np.flatnonzero(~clash)
        if len(free):
            boxes[index] = tuple(float(v) for v in spots[free[0]])
            placed = np.vstack([placed, spots[free[0]]])
    return boxes


def _inside(box: Box, bounds: Box) -> Box:
    """``box`` moved the least that puts it inside ``bounds`` (where it fits)."""
    left, top, right, bottom = box
    dx = max(0.0, bounds[0] - left) - max(0.0, right - bounds[2])
    dy = max(0.0, bounds[1] - top) - max(0.0, bottom - bounds[3])
    return left + dx, top + dy, right + dx, bottom + dy


def overlaps(a: Box, b: Box) -> bool:
    """Whether two boxes share any area (touching edges do not)."""
    return a[0] < b[2] and a[2] > b[0] and a[1] < b[3] and a[3] > b[1]


def leader(anchor: tuple[float, float], box: Box) -> tuple[float, float]:
    """The point of ``box`` nearest ``anchor``: where a leader line from the anchor meets the label."""
    return min(max(anchor[0], box[0]), box[2]), min(max(anchor[1], box[1]), box[3])


def clip_polyline(points, bounds: Box) -> list[list[tuple[float, float]]]:
    """The parts of a polyline inside ``bounds``, each a list of points: a segment that leaves the view is cut
    at its border, and one wholly outside draws nothing."""
    runs: list[list[tuple[float, float]]] = []
    points = [(float(x), float(y)) for x, y in points]
    if len(points) == 1:
        return [points] if _contains(bounds, points[0]) else []
    for a, b in zip(points[:-1], points[1:]):
        segment = _clip_segment(a, b, bounds)
        if segment is None:
            continue
        start, end = segment
        if runs and runs[-1][-1] == start:
            runs[-1].append(end)
        else:
            runs.append([start, end])
    return runs


def _contains(bounds: Box, point: tuple[float, float]) -> bool:
    return bounds[0] <= point[0] <= bounds[2] and bounds[1] <= point[1] <= bounds[3]


def _clip_segment(a, b, bounds: Box):
    """Liang-Barsky: the part of segment a-b inside ``bounds``, or None."""
    (x0, y0), (x1, y1) = a, b
    dx, dy = x1 - x0, y1 - y0
    low, high = 0.0, 1.0
    for p, q in ((-dx, x0 - bounds[0]), (dx, bounds[2] - x0), (-dy, y0 - bounds[1]), (dy, bounds[3] - y0)):
        if p == 0:
            if q < 0:
                return None  # parallel to this edge and outside it
            continue
        t = q / p
        if p < 0:
            low = max(low, t)
        else:
            high = min(high, t)
        if low > high:
            return None
    start = a if low == 0.0 else (x0 + low * dx, y0 + low * dy)
    end = b if high == 1.0 else (x0 + high * dx, y0 + high * dy)
    return start, end
