"""Closed-loop video: highway-env's rendering with the plan, the forecasts and what TNT chose from.

Each frame is the env's own rendering between two bands: a heads-up line on top (time, ego speed,
predictor, plan status, fallbacks) and a legend below. On the road: the ego's plan (blue), every
forecast mode of the other vehicles (orange, more opaque = more likely) and, for the explained
agent, what the paper's Fig. 4 shows: TNT's stage-1 target candidates shaded by score, the M
targets kept, and the K final trajectories with their probabilities.

``save_video`` writes GIF or MP4 by the file's suffix, atomically.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from tnt_plan.scene import DT

# Screens (widths divisible by 16, as H.264 wants; the bands pad the height): straight roads wide and zoomed
# in to 10 px/m (128 m across, 4 lanes 160 px tall), junctions square at highway-env's own scale.
CANDIDATE_COLOURS = "plasma"  # dark blue (unlikely) to yellow (likely), visible on the grey road
CANDIDATE_DECADES = 3.0  # candidate shading spans scores from the best one down to 1/1000 of it
VIDEO_FORMATS = (".gif", ".mp4")

EGO_PLAN = (30, 90, 255)
# A scenario tree's branches after the shared prefix, likeliest first, each with the modes it answers.
SECOND = int(round(1.0 / DT))  # steps between a branch's dots
BRANCH_COLOURS = [(30, 90, 255), (0, 200, 190), (170, 90, 255), (255, 70, 170), (120, 220, 60), (255, 210, 0)]
FORECAST = (255, 140, 0)
EXPLAINED = (220, 20, 90)
TARGET = (20, 20, 20)
BAND_COLOUR = (28, 28, 32)
TEXT = (240, 240, 240)

SWATCH = 28  # px before an item's text for its legend sample
GRADIENT = 60  # px of the candidates' colour bar
ITEM_GAP = 22  # px between items
LINE_HEIGHT = 22
BAND_PADDING = 10
LABEL = (255, 255, 255)
SCALE_METRES = 10.0  # the scale bar's length


def legend(tree: bool, explained: bool) -> list[tuple]:
    """The legend band's items (swatch kind, colour, text): only what the frame can show."""
    items = [("plan", EGO_PLAN, "ego plan, a dot each second" + (" (a tree: shared prefix thick)" if tree else ""))]
    if tree:
        items.append(("line", BRANCH_COLOURS[1], "tree branches, p, with the modes each answers"))
    items.append(("line", FORECAST, "forecasts of the others (opacity = probability)"))
    if explained:
        items += [
            ("line", EXPLAINED, "explained agent (ringed): K trajectories, p"),
            ("gradient", None, f"its stage-1 candidates, score 1/{10 ** CANDIDATE_DECADES:g} of the best to the best"),
            ("ring", None, "its M selected targets"),
        ]
    return items


@functools.lru_cache(maxsize=None)
def _font(size: int):
    """PIL's default font at ``size``, loaded once per size, not on every frame."""
    from PIL import ImageFont

    return ImageFont.load_default(size=size)


def _explained_agents(plan, ego_position: np.ndarray, explain) -> list[int]:
    """The agents whose target selection is drawn: "nearest", "all", "none" or one agent id."""
    chosen = [a for a, f in plan.forecasts.items() if f.target_selection is not None]
    if explain == "none" or not chosen:
        return []
    if explain == "all":
        return chosen
    if explain == "nearest":
        return [min(chosen, key=lambda a: np.linalg.norm(plan.forecasts[a].trajectories[0, 0] - ego_position))]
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
        surface = unwrapped.viewer.sim_surface
        if plan is not None:
            explained = _draw_plan(draw, plan, surface, np.asarray(unwrapped.vehicle.position), explain, rendering.width, unwrapped.road.vehicles)
        _draw_ids(draw, agents or {}, surface)
        _draw_scale(draw, surface, rendering.height)
    road = Image.alpha_composite(rendering, overlay).convert("RGB")
    items = legend(tree or (plan is not None and plan.tree is not None), explain != "none" and plan is not None)
    return _with_bands(road, draw, _heads_up(unwrapped, plan, predictor, fallbacks, explained, explain), items)


def _draw_plan(draw, plan, surface, ego_position: np.ndarray, explain, width: int, vehicles) -> list[int]:
    """The forecasts, the explained agents' target selection and the ego's plan, on the road; the explained agents."""
    small = _font(13)

    def pixels(points):
        return [surface.pos2pix(float(x), float(y)) for x, y in points]

    explained = _explained_agents(plan, ego_position, explain)
    for agent, forecast in plan.forecasts.items():
        if agent in explained:
            continue
        for path, probability in zip(forecast.trajectories, forecast.probabilities):
            draw.line(pixels(path), fill=(*FORECAST, int(110 + 145 * float(probability))), width=2)
    for agent in explained:
        _draw_target_selection(draw, plan.forecasts[agent], pixels, small, width, vehicles)
    if plan.tree is None:
        draw.line(pixels(plan.trajectory[:, :2]), fill=(*EGO_PLAN, 255), width=4)
        _draw_seconds(draw, pixels(plan.trajectory[SECOND::SECOND, :2]), EGO_PLAN, small)
    else:
        _draw_tree(draw, plan, pixels, small, width)
    return explained


def _draw_target_selection(draw, forecast, pixels, font, width: int, vehicles) -> None:
    """What the paper's Fig. 4 shows of one agent: the stage-1 candidates shaded by score, the M targets kept, the K
    trajectories with their probabilities, and a ring around the agent.

    Only candidates within ``CANDIDATE_DECADES`` of the best are drawn, and none on a car: the rest would
    cover every lane in dark dots and hide the traffic."""
    selection = forecast.target_selection
    # Log shading: a few candidates hold most of the mass, and a linear scale shows only them.
    relative = selection.candidate_probabilities / max(selection.candidate_probabilities.max(), 1e-300)
    scores = np.clip(1.0 + np.log10(np.maximum(relative, 1e-300)) / CANDIDATE_DECADES, 0.0, 1.0)
    shown = (scores > 0) & ~_on_a_vehicle(np.asarray(selection.candidates, dtype=float), vehicles)
    for (x, y), colour, score in zip(pixels(selection.candidates[shown]), candidate_colours(scores[shown]), scores[shown]):
        draw.ellipse((x - 3, y - 3, x + 3, y + 3), fill=(*colour, int(140 + 115 * score)))
    for x, y in pixels(selection.targets):
        draw.ellipse((x - 5, y - 5, x + 5, y + 5), outline=(*TARGET, 255), width=2)
    labels = []
    for path, probability in zip(forecast.trajectories, forecast.probabilities):
        points = pixels(path)
        draw.line(points, fill=(*EXPLAINED, int(90 + 165 * float(probability))), width=3)
        labels.append((points[-1], f"{probability:.2f}"))
    _draw_labels(draw, labels, font, width)
    x, y = pixels(forecast.trajectories[:1, 0])[0]
    draw.ellipse((x - 9, y - 9, x + 9, y + 9), outline=(*EXPLAINED, 255), width=2)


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
        heads_up.append(f"agent {explain}: no TNT forecast now (not in range)")
    if plan is not None and plan.tree is not None:
        heads_up.append(f"tree: {plan.tree.count} branches on agent {', '.join(map(str, plan.tree.agents))}, "
                        f"prefix {plan.tree.shared_steps * DT:.1f} s")  # fmt: skip
    return heads_up


def _with_bands(road, draw, heads_up: list[str], items: list[tuple]) -> np.ndarray:
    """``road`` between the heads-up band and the legend band, each wrapped to the road's width (``draw``
    measures the text)."""
    from PIL import Image, ImageDraw

    width, height = road.size
    font = _font(16)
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


def _draw_tree(draw, plan, pixels, font, width: int) -> None:
    """The tree: each branch after the prefix, a dot at each second of it, and the branching agents'
    modes it answers, in one colour per branch, with its probability; then the shared prefix, thick, on top."""
    tree = plan.tree
    labels = []
    for branch in reversed(range(tree.count)):  # the likeliest drawn last, on top
        colour = BRANCH_COLOURS[branch % len(BRANCH_COLOURS)]
        for agent, members in tree.groups[branch].items():
            forecast = plan.forecasts[agent]
            for mode in members:
                draw.line(pixels(forecast.trajectories[mode]), fill=(*colour, 170), width=2)
        # The less likely a branch, the wider its line and dots, drawn first: where branches share a path, each
        # likelier one lies inside the one below it and every branch keeps a visible edge.
        points = pixels(tree.trajectories[branch][tree.shared_steps :, :2])
        draw.line(points, fill=(*colour, 255), width=3 + 3 * branch)
        # Branches on one lane differ in speed, not in path: a dot each second shows where each gets to.
        radius = 5 + 2 * branch
        for x, y in pixels(tree.trajectories[branch][SECOND :: SECOND, :2]):
            draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=(*colour, 255))
        labels.append((points[-1], f"{tree.probability[branch]:.2f}"))
    draw.line(pixels(tree.trajectories[tree.likeliest][: tree.shared_steps + 1, :2]), fill=(*EGO_PLAN, 255), width=6)
    _draw_labels(draw, labels, font, width)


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


def _draw_seconds(draw, points, colour, font) -> None:
    """A dot at each second along a drawn path, labelled "1 s", "2 s", ...: when the ego gets where."""
    for second, (x, y) in enumerate(points, 1):
        draw.ellipse((x - 4, y - 4, x + 4, y + 4), fill=(*colour, 255), outline=(*LABEL, 255))
        draw.text((x, y - 7), f"{second} s", fill=(*LABEL, 255), font=font, anchor="mb", stroke_width=2, stroke_fill=(*colour, 255))


def _draw_ids(draw, agents: dict, surface) -> None:
    """Each car's agent id (the ego is 0), just above it: what "targets of agent N" and ``--explain N`` name."""
    font = _font(12)
    for agent, vehicle in agents.items():
        x, y = surface.pos2pix(float(vehicle.position[0]), float(vehicle.position[1]))
        draw.text((x, y - 0.5 * vehicle.WIDTH * surface.scaling - 1), str(agent), fill=(*LABEL, 255), font=font, anchor="mb",
                  stroke_width=2, stroke_fill=(0, 0, 0, 255))  # fmt: skip


def _draw_scale(draw, surface, height: int) -> None:
    """A ``SCALE_METRES`` bar in the road view's bottom left corner."""
    length = SCALE_METRES * surface.scaling
    x, y = 12, height - 10
    draw.line((x, y, x + length, y), fill=(*LABEL, 255), width=3)
    for end in (x, x + length):
        draw.line((end, y - 5, end, y + 5), fill=(*LABEL, 255), width=2)
    draw.text((x + length + 6, y), f"{SCALE_METRES:g} m", fill=(*LABEL, 255), font=_font(12), anchor="lm", stroke_width=2, stroke_fill=(0, 0, 0, 255))


def candidate_colours(scores: np.ndarray) -> list[tuple[int, int, int]]:
    """RGB of candidate shading scores in [0, 1] (``CANDIDATE_COLOURS``)."""
    from matplotlib import colormaps

    rgb = (np.asarray(colormaps[CANDIDATE_COLOURS](np.asarray(scores, dtype=float)))[..., :3] * 255).astype(int)
    return [tuple(colour) for colour in rgb.tolist()]


def _draw_labels(draw, labels: list[tuple[tuple[float, float], str]], font, width: int) -> None:
    """Probability labels beside trajectory ends, kept inside the frame, each moved down until it overlaps no other."""
    placed: list[tuple[float, float, float, float]] = []
    for (x, y), text in labels:
        left, top, right, bottom = draw.textbbox((x + 6, y - 7), text, font=font, anchor="lt")
        dx = max(0.0, 3 - left) - max(0.0, right + 3 - width)
        left, right = left + dx, right + dx
        step = bottom - top + 2
        while any(left < r and right > l and top < b and bottom > t for l, t, r, b in placed):
            top, bottom = top + step, bottom + step
        placed.append((left, top, right, bottom))
        draw.rectangle((left - 2, top - 1, right + 2, bottom + 1), fill=(255, 255, 255, 210))
        draw.text((left, top), text, fill=(*EXPLAINED, 255), font=font, anchor="lt")


def _swatch_width(kind: str | None) -> int:
    """Pixels a legend item's sample takes before its text (none for a heads-up item)."""
    if kind is None:
        return 0
    return GRADIENT + 8 if kind == "gradient" else SWATCH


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
        x, middle = 10, y + 9
        for kind, colour, text in line:
            if kind == "line":
                draw.line((x, middle, x + 22, middle), fill=colour, width=4)
            elif kind == "plan":
                draw.line((x, middle, x + 22, middle), fill=colour, width=4)
                draw.ellipse((x + 8, middle - 4, x + 16, middle + 4), fill=colour, outline=LABEL)
            elif kind == "gradient":
                for i, colour in enumerate(candidate_colours(np.linspace(0.0, 1.0, GRADIENT))):
                    draw.rectangle((x + i, middle - 5, x + i, middle + 5), fill=colour)
            elif kind == "ring":
                draw.ellipse((x + 6, middle - 5, x + 16, middle + 5), outline=TEXT, width=2)
            x += _swatch_width(kind)
            draw.text((x, y), text, fill=TEXT, font=font)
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
