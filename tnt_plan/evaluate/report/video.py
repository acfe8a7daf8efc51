"""Closed-loop video: highway-env's rendering with the plan, the forecasts and what TNT chose from.

Each frame is the env's own rendering between two thin bands: a heads-up line on top (time, ego speed,
predictor, plan status, fallbacks) and a one- or two-line legend below. On the road: the ego's plan (blue)
and every forecast mode of the other vehicles (orange, more opaque = more likely), each with a dot every
second, so that where each gets to when can be compared, and, for the explained agent, what the paper's
Fig. 4 shows: TNT's stage-1 target candidates shaded by score, the M targets kept, and the K final
trajectories with their probabilities. Paths are cut at the view's border; the labels (seconds, agent
ids, probabilities) are placed so that none covers another (``labels``).

``save_video`` writes GIF or MP4 by the file's suffix, atomically.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from tnt_plan.evaluate.report.labels import Tags, clip_polyline
from tnt_plan.scene import DT

# Screens (widths divisible by 16, as H.264 wants; the bands pad the height): straight roads wide and zoomed
# in to 10 px/m (128 m across, 4 lanes 160 px tall), junctions square at highway-env's own scale.
CANDIDATE_COLOURS = "plasma"  # dark blue (unlikely) to yellow (likely), visible on the grey road
CANDIDATE_DECADES = 3.0  # candidate shading spans scores from the best one down to 1/1000 of it
VIDEO_FORMATS = (".gif", ".mp4")

EGO_PLAN = (30, 90, 255)
# A scenario tree's branches after the shared prefix, likeliest first, each with the modes it answers.
SECOND = int(round(1.0 / DT))  # steps between a path's dots
BRANCH_COLOURS = [(30, 90, 255), (0, 200, 190), (170, 90, 255), (255, 70, 170), (120, 220, 60), (255, 210, 0)]
FORECAST = (255, 140, 0)
EXPLAINED = (220, 20, 90)
TARGET = (20, 20, 20)
BAND_COLOUR = (28, 28, 32)
TEXT = (240, 240, 240)
LABEL = (255, 255, 255)

BAND_FONT = 14
SWATCH = 24  # px before an item's text for its legend sample
GRADIENT = 40  # px of the candidates' colour bar
ITEM_GAP = 14  # px between items
LINE_HEIGHT = 18
BAND_PADDING = 6
SCALE_METRES = 10.0  # the scale bar's length
FORECAST_WIDTH = 3  # px of the other vehicles' forecast lines
# Which labels win a spot first (and are dropped last): the ego's seconds, the tree's branches, agent ids,
# then the explained agent's modes by probability (in [0, 1]).
SECONDS_PRIORITY, BRANCH_PRIORITY, ID_PRIORITY = 4.0, 3.0, 2.0


def legend(tree: bool, explained: bool) -> list[tuple]:
    """The legend band's items (swatch kind, colour, text): only what the frame can show."""
    items = [("plan", EGO_PLAN, "ego plan, dots 1 s apart" + (", shared prefix thick" if tree else ""))]
    if tree:
        items.append(("line", BRANCH_COLOURS[1], "branches: p, modes answered"))
    items.append(("forecast", FORECAST, "forecasts, opacity = p"))
    if explained:
        items += [
            ("line", EXPLAINED, "ringed agent: K paths, p"),
            ("gradient", None, "its candidates by score"),
            ("ring", None, "its M targets"),
        ]
    return items


@functools.lru_cache(maxsize=None)
def _font(size: int):
    """PIL's default font at ``size``, loaded once per size, not on every frame."""
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _explained_agents(forecasts: dict, ego_position: np.ndarray, explain) -> list[int]:
    """The agents whose target selection is drawn, of ``forecasts``: "nearest", "all", "none" or one agent id."""
    chosen = [a for a, f in forecasts.items() if f.target_selection is not None]
    if explain == "none" or not chosen:
        return []
    if explain == "all":
        return chosen
    if explain == "nearest":
        return [min(chosen, key=lambda a: np.linalg.norm(forecasts[a].trajectories[0, 0] - ego_position))]
    return [int(explain)] if int(explain) in chosen else []


def check_explain(explain) -> None:
    """ValueError unless ``explain`` is "nearest", "all", "none" or an agent id."""
    if explain in ("nearest", "all", "none"):
        return
    try:
        int(explain)
    except (TypeError, ValueError):
        raise ValueError(f"explain must be 'nearest', 'all', 'none' or an agent id, got {explain!r}") from None


def draw_frame(env, plan=None, *, predictor: str = "", fallbacks: int = 0, explain="nearest", agents: dict | None = None,
               tree: bool = False) -> np.ndarray:
    """One video frame (W wide, uint8 RGB): heads-up band, the rendering with overlays, legend band.

    :param env: the env, rendering with ``render_mode="rgb_array"``
    :param plan: the planner's last ``Plan`` (None: the env's rendering and the heads-up line only)
    :param predictor: the predictor's name, for the heads-up line
    :param fallbacks: fallbacks so far in the episode
    :param explain: whose target selection to draw: "nearest" (to the ego), "all", "none" or an agent id
    :param agents: {agent id: vehicle} (``SceneRecorder.vehicles_on_road``): each car is labelled with its id
    :param tree: the planner may branch (``max_branches`` > 1): the legend keeps the tree's items on every frame
    """
    from PIL import Image, ImageDraw

    check_explain(explain)
    rendering = Image.fromarray(_render(env)).convert("RGBA")
    unwrapped = env.unwrapped
    overlay = Image.new("RGBA", rendering.size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(overlay)
    explained = []
    if unwrapped.viewer is not None:
        road = _Overlay(draw, unwrapped.viewer.sim_surface, rendering.size)
        if plan is not None:
            explained = _draw_plan(road, plan, np.asarray(unwrapped.vehicle.position), explain, unwrapped.road.vehicles, agents or {})
        _tag_ids(road, agents or {})
        road.draw_tags()
        _draw_scale(draw, road.surface, rendering.height)
    road = Image.alpha_composite(rendering, overlay).convert("RGB")
    items = legend(tree or (plan is not None and plan.tree is not None), explain != "none" and plan is not None)
    return _with_bands(road, draw, _heads_up(unwrapped, plan, predictor, fallbacks, explained, explain), items)


class _Overlay(Tags):
    """The road's overlay as it is drawn: paths cut at the view's border, dots, and the labels to place last."""

    def __init__(self, draw, surface, size: tuple[int, int]):
        super().__init__(draw, (0.0, 0.0, float(size[0]), float(size[1])))
        self.surface = surface

    def pixels(self, points) -> list[tuple[int, int]]:
        return [self.surface.pos2pix(float(x), float(y)) for x, y in points]

    def in_view(self, forecast, vehicle=None) -> bool:
        """Whether the forecast agent is in view: some of its ``vehicle``'s body, or (no vehicle) its first forecast
        point. The forecasts of cars out of view would enter it from nowhere."""
        if vehicle is None:
            return self.inside(self.pixels(forecast.trajectories[:1, 0])[0])
        x, y = self.surface.pos2pix(float(vehicle.position[0]), float(vehicle.position[1]))
        margin = 0.5 * vehicle.LENGTH * self.surface.scaling
        return self.bounds[0] - margin <= x <= self.bounds[2] + margin and self.bounds[1] - margin <= y <= self.bounds[3] + margin

    def path(self, points, colour, alpha: int, width: int):
        """A world polyline, cut at the view's border; its end in pixels where in view (None: not)."""
        pixels = self.pixels(points)
        for run in clip_polyline(pixels, self.bounds):
            self.draw.line(run, fill=(*colour, alpha), width=width)
        return pixels[-1] if self.inside(pixels[-1]) else None

    def dots(self, points, colour, alpha: int, radius: float, obstacle: bool = False, edge=None) -> list[tuple[int, int]]:
        """A dot at each world point in view (``edge``: its outline colour); ``obstacle``: no label may cover them.
        The dots drawn, in pixels."""
        drawn = [p for p in self.pixels(points) if self.inside(p)]
        for x, y in drawn:
            outline = None if edge is None else (*edge, alpha)
            self.draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=(*colour, alpha), outline=outline)
            if obstacle:
                self.obstacles.append((x - radius, y - radius, x + radius, y + radius))
        return drawn


def _dark(colour) -> tuple[int, int, int]:
    """A forecast's dots' edge: a darker shade of its colour, so that a dot each second reads as a bead on its line,
    not as one of TNT's candidate dots (unedged)."""
    return tuple(c // 2 for c in colour)


def _seconds(path: np.ndarray, first: int) -> np.ndarray:
    """The points of ``path`` each second: ``first`` is the index of 1 s (forecasts start at dt, plans at 0)."""
    return path[first::SECOND]


def _draw_plan(road: _Overlay, plan, ego_position: np.ndarray, explain, vehicles, agents: dict) -> list[int]:
    """The forecasts of the cars in view (``agents``: {id: vehicle}, where known), the explained agents' target
    selection and the ego's plan, on the road; the explained agents."""
    forecasts = {agent: f for agent, f in plan.forecasts.items() if road.in_view(f, agents.get(agent))}
    explained = _explained_agents(forecasts, ego_position, explain)
    for agent, forecast in forecasts.items():
        if agent in explained:
            continue
        for path, probability in zip(forecast.trajectories, forecast.probabilities):
            alpha = int(110 + 145 * float(probability))
            road.path(path, FORECAST, alpha, FORECAST_WIDTH)
            road.dots(_seconds(path, SECOND - 1), FORECAST, alpha, 3.5, edge=_dark(FORECAST))
    for agent in explained:
        _draw_target_selection(road, plan.forecasts[agent], vehicles)
    if plan.tree is None:
        road.path(plan.trajectory[:, :2], EGO_PLAN, 255, 4)
        _draw_seconds(road, _seconds(plan.trajectory[:, :2], SECOND), EGO_PLAN)
    else:
        _draw_tree(road, plan)
    return explained


def _draw_target_selection(road: _Overlay, forecast, vehicles) -> None:
    """What the paper's Fig. 4 shows of one agent: the stage-1 candidates shaded by score, the M targets kept, the K
    trajectories with their probabilities, and a ring around the agent.

    Only candidates within ``CANDIDATE_DECADES`` of the best are drawn, and none on a car: the rest would
    cover every lane in dark dots and hide the traffic."""
    draw, selection = road.draw, forecast.target_selection
    # Log shading: a few candidates hold most of the mass, and a linear scale shows only them.
    relative = selection.candidate_probabilities / max(selection.candidate_probabilities.max(), 1e-300)
    scores = np.clip(1.0 + np.log10(np.maximum(relative, 1e-300)) / CANDIDATE_DECADES, 0.0, 1.0)
    shown = (scores > 0) & ~_on_a_vehicle(np.asarray(selection.candidates, dtype=float), vehicles)
    for (x, y), colour, score in zip(road.pixels(selection.candidates[shown]), candidate_colours(scores[shown]), scores[shown]):
        draw.ellipse((x - 3, y - 3, x + 3, y + 3), fill=(*colour, int(140 + 115 * score)))
    for x, y in road.pixels(selection.targets):
        draw.ellipse((x - 5, y - 5, x + 5, y + 5), outline=(*TARGET, 255), width=2)
    for path, probability in zip(forecast.trajectories, forecast.probabilities):
        alpha = int(90 + 165 * float(probability))
        end = road.path(path, EXPLAINED, alpha, 3)
        road.dots(_seconds(path, SECOND - 1), EXPLAINED, alpha, 3.5, edge=_dark(EXPLAINED))
        if end is not None:
            road.tag(end, f"{probability:.2f}", float(probability), _font(13), colour=EXPLAINED, background=(255, 255, 255, 210))
    x, y = road.pixels(forecast.trajectories[:1, 0])[0]
    draw.ellipse((x - 9, y - 9, x + 9, y + 9), outline=(*EXPLAINED, 255), width=2)
    road.obstacles.append((x - 9, y - 9, x + 9, y + 9))  # no label hides whom the frame explains


def _heads_up(unwrapped, plan, predictor: str, fallbacks: int, explained: list[int], explain) -> list[str]:
    """The heads-up band's items: time, ego speed, predictor, plan status, fallbacks, and the explained agents and
    the tree where there are; an agent asked for by id that has no forecast says so."""
    ego = unwrapped.vehicle
    status = "-" if plan is None else plan.status
    heads_up = [f"t {float(unwrapped.time):.1f} s", f"ego {float(ego.speed):.1f} m/s", f"predictor {predictor or '-'}",
                f"plan: {status}", f"fallbacks {fallbacks}"]  # fmt: skip
    if explained:
        heads_up.append(f"targets of agent {', '.join(map(str, explained))}")
    elif plan is not None and explain not in ("nearest", "all", "none"):
        heads_up.append(f"agent {explain}: no TNT forecast now (out of range or view)")
    if plan is not None and plan.tree is not None:
        heads_up.append(f"tree: {plan.tree.count} branches on agent {', '.join(map(str, plan.tree.agents))}, "
                        f"prefix {plan.tree.shared_steps * DT:.1f} s")  # fmt: skip
    return heads_up


def _with_bands(road, draw, heads_up: list[str], items: list[tuple]) -> np.ndarray:
    """``road`` between the heads-up band and the legend band, each wrapped to the road's width (``draw``
    measures the text)."""
    from PIL import Image, ImageDraw

    width, height = road.size
    font = _font(BAND_FONT)
    top = _layout(draw, [(None, None, text) for text in heads_up], width, font)
    bottom = _layout(draw, items, width, font)
    top_height = BAND_PADDING + LINE_HEIGHT * len(top)
    bottom_height = BAND_PADDING + LINE_HEIGHT * len(bottom)
    bottom_height += -(top_height + height + bottom_height) % 16  # H.264 wants sizes divisible by 16
    frame = Image.new("RGB", (width, top_height + height + bottom_height), BAND_COLOUR)
    frame.paste(road, (0, top_height))
    draw = ImageDraw.Draw(frame)
    _draw_band(draw, top, BAND_PADDING // 2, font)
    _draw_band(draw, bottom, top_height + height + BAND_PADDING // 2, font)
    return np.asarray(frame)


def _draw_tree(road: _Overlay, plan) -> None:
    """The tree: each branch after the prefix, a dot at each second of it, and the branching agents'
    modes it answers, in one colour per branch, with its probability; then the shared prefix, thick, on top."""
    tree = plan.tree
    for branch in reversed(range(tree.count)):  # the likeliest drawn last, on top
        colour = BRANCH_COLOURS[branch % len(BRANCH_COLOURS)]
        for agent, members in tree.groups[branch].items():
            forecast = plan.forecasts[agent]
            for mode in members:
                road.path(forecast.trajectories[mode], colour, 170, 2)
                road.dots(_seconds(forecast.trajectories[mode], SECOND - 1), colour, 170, 3.5, edge=_dark(colour))
        # The less likely a branch, the wider its line and dots, drawn first: where branches share a path, each
        # likelier one lies inside the one below it and every branch keeps a visible edge.
        end = road.path(tree.trajectories[branch][tree.shared_steps :, :2], colour, 255, 3 + 3 * branch)
        # Branches on one lane differ in speed, not in path: a dot each second shows where each gets to.
        road.dots(_seconds(tree.trajectories[branch][:, :2], SECOND), colour, 255, 5 + 2 * branch, obstacle=True)
        if end is not None:
            road.tag(end, f"{tree.probability[branch]:.2f}", BRANCH_PRIORITY + float(tree.probability[branch]), _font(13), colour=EXPLAINED,
                     background=(255, 255, 255, 210))  # fmt: skip
    road.path(tree.trajectories[tree.likeliest][: tree.shared_steps + 1, :2], EGO_PLAN, 255, 6)


def _render(env) -> np.ndarray:
    """The env's rendering; on a wide screen the camera follows the ego along the road but holds the middle of
    the road's lanes (``RoadCamera``), so that the strip shows every lane and no empty grey."""
    frame = env.render()
    viewer = env.unwrapped.viewer
    if viewer is not None and viewer.observer_vehicle is None and env.unwrapped.config["screen_width"] > 2 * env.unwrapped.config["screen_height"]:
        viewer.observer_vehicle = RoadCamera(env.unwrapped)
        frame = env.render()  # the first frame, as every later one will be
    return frame


class RoadCamera:
    """Where highway-env's viewer centres a wide strip: the ego's x and the middle of the lanes within 50 m of it."""

    def __init__(self, unwrapped):
        self.env = unwrapped

    @property
    def position(self) -> np.ndarray:
        ego = np.asarray(self.env.vehicle.position, dtype=float)
        sides = []
        for lane in self.env.road.network.lanes_list():
            s, _ = lane.local_coordinates(ego)
            if -50.0 <= s <= lane.length + 50.0:
                width = lane.width_at(s)
                sides += [lane.position(s, -width / 2)[1], lane.position(s, width / 2)[1]]
        return np.array([ego[0], 0.5 * (min(sides) + max(sides))]) if sides else ego


def _on_a_vehicle(points: np.ndarray, vehicles) -> np.ndarray:
    """Which of the world ``points`` lie on one of the ``vehicles`` (its rectangle, a metre of margin)."""
    covered = np.zeros(len(points), bool)
    for vehicle in vehicles:
        c, s = np.cos(vehicle.heading), np.sin(vehicle.heading)
        d = points - np.asarray(vehicle.position)
        along, across = d @ [c, s], d @ [-s, c]
        covered |= (np.abs(along) <= vehicle.LENGTH / 2 + 1.0) & (np.abs(across) <= vehicle.WIDTH / 2 + 0.5)
    return covered


def _draw_seconds(road: _Overlay, points, colour) -> None:
    """A dot at each second along the ego's plan, labelled "1 s", "2 s", ...: when the ego gets where."""
    for second, point in enumerate(points, 1):
        for dot in road.dots([point], colour, 255, 4, obstacle=True, edge=LABEL):
            road.tag(dot, f"{second} s", SECONDS_PRIORITY, _font(13), stroke=colour, above=True)


def _tag_ids(road: _Overlay, agents: dict) -> None:
    """Each car's agent id (the ego is 0), just above it: what "targets of agent N" and ``--explain N`` name."""
    for agent, vehicle in agents.items():
        x, y = road.surface.pos2pix(float(vehicle.position[0]), float(vehicle.position[1]))
        # Anchored just inside the car's top edge: the tag sits 1 px above the car, and a leader, if any, starts on it.
        top = y - 0.5 * vehicle.WIDTH * road.surface.scaling
        road.tag((x, top + 5), str(agent), ID_PRIORITY, _font(12), stroke=(0, 0, 0), above=True)


def _draw_scale(draw, surface, height: int) -> None:
    """A ``SCALE_METRES`` bar in the road view's bottom left corner, on a dark box: it reads on any road."""
    font = _font(12)
    length = SCALE_METRES * surface.scaling
    x, y = 12, height - 12
    text = f"{SCALE_METRES:g} m"
    right = x + length + 6 + draw.textlength(text, font=font)
    draw.rounded_rectangle((x - 6, y - 9, right + 6, y + 8), radius=4, fill=(0, 0, 0, 160))
    draw.line((x, y, x + length, y), fill=(*LABEL, 255), width=3)
    for end in (x, x + length):
        draw.line((end, y - 5, end, y + 5), fill=(*LABEL, 255), width=2)
    draw.text((x + length + 6, y), text, fill=(*LABEL, 255), font=font, anchor="lm")


def candidate_colours(scores: np.ndarray) -> list[tuple[int, int, int]]:
    """RGB of candidate shading scores in [0, 1] (``CANDIDATE_COLOURS``)."""
    from matplotlib import colormaps

    rgb = (np.asarray(colormaps[CANDIDATE_COLOURS](np.asarray(scores, dtype=float)))[..., :3] * 255).astype(int)
    return [tuple(colour) for colour in rgb.tolist()]


def _swatch_width(kind: str | None) -> int:
    """Pixels a legend item's sample takes before its text (none for a heads-up item)."""
    if kind is None:
        return 0
    return GRADIENT + 6 if kind == "gradient" else SWATCH


def _layout(draw, items, width: int, font) -> list[list[tuple]]:
    """Items (swatch kind or None, colour, text) wrapped into lines that fit ``width``."""
    lines: list[list[tuple]] = [[]]
    x = 10
    for item in items:
        size = _swatch_width(item[0]) + int(draw.textlength(item[2], font=font)) + ITEM_GAP
        if lines[-1] and x + size > width:
            lines.append([])
            x = 10
        lines[-1].append(item)
        x += size
    return lines


def _draw_band(draw, lines: list[list[tuple]], y: int, font) -> None:
    for line in lines:
        x, middle = 10, y + LINE_HEIGHT // 2
        for kind, colour, text in line:
            if kind in ("line", "plan", "forecast"):
                draw.line((x, middle, x + 18, middle), fill=colour, width=4 if kind == "plan" else 3)
            if kind in ("plan", "forecast"):  # edged as on the road: the plan's dots white, the forecasts' darker
                draw.ellipse((x + 5, middle - 4, x + 13, middle + 4), fill=colour, outline=LABEL if kind == "plan" else _dark(colour))
            elif kind == "gradient":
                for i, colour in enumerate(candidate_colours(np.linspace(0.0, 1.0, GRADIENT))):
                    draw.rectangle((x + i, middle - 4, x + i, middle + 4), fill=colour)
            elif kind == "ring":
                draw.ellipse((x + 5, middle - 5, x + 15, middle + 5), outline=TEXT, width=2)
            x += _swatch_width(kind)
            draw.text((x, middle), text, fill=TEXT, font=font, anchor="lm")
            x += int(draw.textlength(text, font=font)) + ITEM_GAP
        y += LINE_HEIGHT


def save_frame(frame: np.ndarray, path: str | Path) -> None:
    """Write one frame as a PNG, atomically."""
    import imageio.v3 as iio

    from tnt_plan.io import write_atomic

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda handle: iio.imwrite(handle, frame, extension=".png"))


def save_video(frames: list[np.ndarray], path: str | Path, fps: int = 10) -> None:
    """Write ``frames`` as a GIF or an MP4 (H.264), chosen by the suffix of ``path``, atomically."""
    import imageio.v3 as iio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_FORMATS:
        raise ValueError(f"video {path}: the suffix must be one of {', '.join(VIDEO_FORMATS)}")
    if not frames:
        raise ValueError(f"video {path}: no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    # A heads-up band that wraps onto another line makes a frame taller: pad the others below, in the band colour.
    height = max(frame.shape[0] for frame in frames)
    frames = [f if len(f) == height else np.concatenate([f, np.broadcast_to(np.array(BAND_COLOUR, f.dtype), (height - len(f), *f.shape[1:]))])
              for f in frames]  # fmt: skip
    # The temporary file keeps the suffix: imageio picks the format by it.
    tmp = path.with_name(f"{path.stem}.tmp{suffix}")
    if suffix == ".gif":
        iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000 / fps, loop=0)
    else:
        iio.imwrite(tmp, np.stack(frames), plugin="FFMPEG", fps=fps, codec="libx264", macro_block_size=16)
    os.replace(tmp, path)


def blank_frames(frames) -> list[int]:
    """Indices of frames whose rendering is blank: one colour fills 99 % of the frame's middle half.

    The middle half of the rows lies inside the rendering whatever the bands' heights. SDL's
    "dummy" video driver (pygame-ce 2.5) renders such frames; a drawn road never does.
    """
    blank = []
    for index, frame in enumerate(frames):
        frame = np.asarray(frame)
        rows = len(frame)
        rendering = frame[rows // 4 : rows - rows // 4, :, :3].reshape(-1, 3)
        _, counts = np.unique(rendering, axis=0, return_counts=True)
        if counts.max() > 0.99 * len(rendering):
            blank.append(index)
    return blank
