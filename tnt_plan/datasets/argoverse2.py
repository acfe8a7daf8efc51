"""Argoverse 2 motion-forecasting scenarios as Scenes.

One scenario is a folder with ``scenario_<id>.parquet`` (one row per track and timestep, 110 steps
at 10 Hz: 0-49 observed, 50-109 future) and ``log_map_archive_<id>.json`` (the local vector map).
``load_scenario`` turns it into a :class:`Scene` at the last observed step (49) plus the ground
truth future.

Choices:

- **pyarrow and json, not the av2 package.** av2 (a Rust extension built with maturin) depends on
  torch, kornia, opencv-python, pandas, polars, numba, scipy, pyproj, av, nox and a git-only
  TrackEval; we need twelve parquet columns and the lane boundaries of the map JSON, which pyarrow
  (already installed) and the standard library read directly.
- **Time.** AV2 is 10 Hz, the Scene's default rate, so the default history (10 past steps + now)
  is steps 39..49 as recorded. Another ``dt`` must be a whole multiple of 0.1 s and is taken by
  stride (every k-th step counted back from step 49), never by interpolation; the future uses the
  same stride, so ``futures`` are at the Scene's ``dt`` (10 Hz, 60 steps by default).
  ``scene.time`` is seconds since the scenario's first step (4.9 s by default).
- **Agents.** Tracks observed at step 49 whose ``object_type`` is one of the dynamic types
  (vehicle, bus, motorcyclist, cyclist, pedestrian); static, background, construction,
  riderless_bicycle and unknown tracks are dropped by default (``agent_types`` changes that). The
  focal agent and the AV are always kept. Rows are ordered focal, AV, then the rest by id.
- **Ids.** AV2 track ids are strings. Numeric ones keep their value as int; the others ("AV")
  get the ints after the largest numeric id. ``track_ids`` maps each AV2 string to its int.
- **Ego.** ``scene.ego_id`` is the AV (the recording vehicle); where the AV is not observed at
  step 49 (never seen in AV2, but possible in a trimmed file) the focal agent is the ego.
- **State.** Position, velocity and heading straight from the file (city frame, metres, m/s,
  radians). Steps where a track was not observed are invalid and hold zeros.
- **Sizes.** AV2 gives none; per-type defaults from ``DEFAULT_SIZES`` (vehicle 4.5 x 2.0 m, bus
  12 x 2.5 m, ...; 1 x 1 m for any other type).
- **Futures.** Only for kept agents with every future step present (a full 6 s); none for a
  test-split file, which ends at step 49.
- **Lanes.** ``lane_segments`` of type VEHICLE and BUS by default (BIKE lanes would hand a
  vehicle predictor targets on cycle paths; ``lane_types`` changes that). The centerline is the
  map's where it has at least two points, else the mean of the two boundaries after resampling
  both to the same number of points by arc length. Width is the mean distance between those paired
  boundary points. The centerline is resampled about 1 m apart with ``resample_polyline`` and
  cropped around the focal agent out to the farthest kept agent plus ``lane_range`` (``Lane.crop``:
  the longest run inside; a crop of one point is dropped), which the Scene's ``lane_region`` says.
  The map has no speed limits, so ``speed_limit`` is None. The lane id is the segment id as text.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from tnt_plan.scene import Lane, Scene, arc_length, resample_polyline

SOURCE_DT = 0.1  # AV2 is sampled at 10 Hz
CURRENT_STEP = 49  # the last observed timestep
NUM_STEPS = 110
AV_TRACK_ID = "AV"

REQUIRED_COLUMNS = (
    "track_id", "object_type", "object_category", "timestep", "position_x", "position_y",
    "heading", "velocity_x", "velocity_y", "scenario_id", "focal_track_id", "city",
)  # fmt: skip

DYNAMIC_TYPES = ("vehicle", "bus", "motorcyclist", "cyclist", "pedestrian")
DEFAULT_LANE_TYPES = ("VEHICLE", "BUS")

# [length, width] in metres; AV2 has no object sizes.
DEFAULT_SIZES = {
    "vehicle": (4.5, 2.0),
    "bus": (12.0, 2.5),
    "motorcyclist": (2.0, 0.8),
    "cyclist": (1.8, 0.7),
    "riderless_bicycle": (1.8, 0.7),
    "pedestrian": (0.5, 0.5),
    "static": (4.5, 2.0),  # mostly parked vehicles
}
FALLBACK_SIZE = (1.0, 1.0)
FALLBACK_LANE_WIDTH = 3.5  # where the two boundaries touch


@dataclass(frozen=True)
class Av2Scenario:
    """One AV2 scenario: the Scene at the last observed step and the ground-truth future.

    ``futures[agent_id]`` is (T, 2) world positions at dt, 2 dt, ..., T dt after ``scene.time``.
    """

    scenario_id: str
    city: str
    scene: Scene
    focal_id: int
    futures: dict[int, np.ndarray]
    track_ids: dict[str, int]  # AV2 track id -> scene agent id (every track in the file)
    object_types: dict[int, str]  # agent id -> AV2 object_type
    object_categories: dict[int, int] = field(default_factory=dict)  # 0 fragment, 1 unscored, 2 scored, 3 focal

    @property
    def has_future(self) -> bool:
        return bool(self.futures)


def scenario_files(folder_or_parquet: str | Path) -> tuple[Path, Path]:
    """The parquet and map JSON of one scenario.

    :param folder_or_parquet: the scenario folder, or its ``scenario_<id>.parquet``
    :return: (parquet path, map JSON path)
    """
    path = Path(folder_or_parquet)
    if path.is_dir():
        parquets = sorted(path.glob("scenario_*.parquet"))
        if len(parquets) != 1:
            raise ValueError(f"{path}: expected one scenario_*.parquet, found {len(parquets)}")
        parquet = parquets[0]
    elif path.is_file():
        parquet = path
    else:
        raise ValueError(f"{path}: no such scenario folder or parquet file")
    scenario_id = parquet.stem.removeprefix("scenario_")
    map_json = parquet.parent / f"log_map_archive_{scenario_id}.json"
    if not map_json.is_file():
        maps = sorted(parquet.parent.glob("log_map_archive_*.json"))
        if len(maps) != 1:
            raise ValueError(f"{parquet.parent}: no map file log_map_archive_{scenario_id}.json")
        map_json = maps[0]
    return parquet, map_json


def scenario_folders(root: str | Path) -> list[Path]:
    """Every scenario folder directly under ``root`` (sorted by name).

    :param root: a folder of AV2 scenario folders
    :return: the folders that hold a ``scenario_*.parquet``
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: no such folder")
    return sorted(folder for folder in root.iterdir() if folder.is_dir() and any(folder.glob("scenario_*.parquet")))


def read_tracks(parquet: str | Path) -> dict[str, np.ndarray]:
    """The scenario's rows as numpy columns.

    :param parquet: path of ``scenario_<id>.parquet``
    :return: column name -> (N,) array, for the columns in ``REQUIRED_COLUMNS``
    """
    try:
        schema = pq.read_schema(parquet)
    except (OSError, pa.ArrowException) as error:
        raise ValueError(f"{parquet}: cannot read parquet ({error})") from error
    missing = [name for name in REQUIRED_COLUMNS if name not in schema.names]
    if missing:
        raise ValueError(f"{parquet}: missing columns {missing}")
    try:
        table = pq.read_table(parquet, columns=list(REQUIRED_COLUMNS))
    except (OSError, pa.ArrowException) as error:
        raise ValueError(f"{parquet}: cannot read parquet ({error})") from error
    if table.num_rows == 0:
        raise ValueError(f"{parquet}: no rows")
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in REQUIRED_COLUMNS}
    for name in ("position_x", "position_y", "heading", "velocity_x", "velocity_y"):
        columns[name] = columns[name].astype(float)
    for name in ("timestep", "object_category"):
        columns[name] = columns[name].astype(np.int64)
    if columns["timestep"].min() < 0 or columns["timestep"].max() >= NUM_STEPS:
        raise ValueError(f"{parquet}: timestep outside 0..{NUM_STEPS - 1}")
    return columns


def integer_track_ids(track_ids: list[str]) -> dict[str, int]:
    """Map AV2 string track ids to ints: numeric ids keep their value, others follow the largest."""
    numeric = {track: int(track) for track in track_ids if track.isdigit()}
    next_id = max(numeric.values(), default=-1) + 1
    mapping = dict(numeric)
    for track in sorted(set(track_ids) - set(numeric)):
        mapping[track] = next_id
        next_id += 1
    return mapping


def _points(polyline: list[dict], what: str) -> np.ndarray:
    try:
        return np.array([[point["x"], point["y"]] for point in polyline], dtype=float).reshape(-1, 2)
    except (KeyError, TypeError) as error:
        raise ValueError(f"{what}: points must be {{x, y, z}} objects ({error})") from error


def _resample_count(points: np.ndarray, count: int) -> np.ndarray:
    """``count`` points evenly spaced by arc length along ``points``."""
    arc = arc_length(points)
    if arc[-1] == 0:
        return np.repeat(points[:1], count, axis=0)
    s = np.linspace(0.0, arc[-1], count)
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], axis=1)


def lane_from_segment(segment: dict, spacing: float = 1.0) -> Lane:
    """A Lane from one AV2 ``lane_segments`` entry.

    :param segment: the JSON object of one lane segment
    :param spacing: distance between centerline points [m]
    :return: the lane, id = segment id as text
    """
    lane_id = str(segment.get("id", "?"))
    if "left_lane_boundary" not in segment or "right_lane_boundary" not in segment:
        raise ValueError(f"lane segment {lane_id}: missing left_lane_boundary or right_lane_boundary")
    left = _points(segment["left_lane_boundary"], f"lane segment {lane_id} left boundary")
    right = _points(segment["right_lane_boundary"], f"lane segment {lane_id} right boundary")
    if len(left) < 2 or len(right) < 2:
        raise ValueError(f"lane segment {lane_id}: boundaries need at least two points")
    # Pair the boundaries point by point at equal arc-length fractions.
    count = max(len(left), len(right), 10)
    left, right = _resample_count(left, count), _resample_count(right, count)
    width = float(np.mean(np.linalg.norm(left - right, axis=1)))
    if not np.isfinite(width) or width <= 0.1:
        width = FALLBACK_LANE_WIDTH
    centerline = _points(segment.get("centerline") or [], f"lane segment {lane_id} centerline")
    if len(centerline) < 2:
        centerline = 0.5 * (left + right)
    return Lane(lane_id, resample_polyline(centerline, spacing), width)


def read_lanes(map_json: str | Path, lane_types: tuple[str, ...] = DEFAULT_LANE_TYPES, spacing: float = 1.0) -> list[Lane]:
    """Every lane of the chosen types in an AV2 map archive.

    :param map_json: path of ``log_map_archive_<id>.json``
    :param lane_types: AV2 ``lane_type`` values to keep
    :param spacing: distance between centerline points [m]
    :return: lanes, in the file's order
    """
    try:
        with open(map_json) as file:
            archive = json.load(file)
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"{map_json}: cannot read map JSON ({error})") from error
    if not isinstance(archive, dict) or not isinstance(archive.get("lane_segments"), dict):
        raise ValueError(f"{map_json}: no 'lane_segments' object")
    return [
        lane_from_segment(segment, spacing)
        for segment in archive["lane_segments"].values()
        if segment.get("lane_type") in lane_types
    ]


def _stride(history_steps: int, dt: float, lane_range: float) -> int:
    """Source steps per Scene step; ValueError for a ``dt``, history or ``lane_range`` that no AV2 file can give."""
    stride = int(round(dt / SOURCE_DT))
    if stride < 1 or abs(stride * SOURCE_DT - dt) > 1e-9:
        raise ValueError(f"dt must be a whole multiple of {SOURCE_DT} s, got {dt}")
    if history_steps < 0 or history_steps * stride > CURRENT_STEP:
        observed = CURRENT_STEP * SOURCE_DT
        raise ValueError(f"history_steps * dt must fit in the {observed:.1f} s observed, got {history_steps} steps of {dt} s")
    if lane_range <= 0:
        raise ValueError(f"lane_range must be positive, got {lane_range}")
    return stride


@dataclass(frozen=True)
class _ScenarioFile:
    """What ``load_scenario`` reads from one scenario parquet: its ids and its tracks on a dense (track, timestep) grid."""

    parquet: Path
    scenario_id: str
    city: str
    focal_track: str
    track_ids: dict[str, int]  # AV2 track id -> scene agent id
    row_of: dict[str, int]  # AV2 track id -> grid row, in agent id order
    states: np.ndarray  # (tracks, NUM_STEPS, 5) [x, y, vx, vy, heading], zeros where absent
    present: np.ndarray  # (tracks, NUM_STEPS) bool
    object_type: dict[str, str]  # AV2 track id -> object_type
    category: dict[str, int]  # AV2 track id -> object_category


def _read_scenario_file(parquet: Path) -> _ScenarioFile:
    """The parquet's tracks on the grid; ValueError where the focal track has no rows or a track has two for one step."""
    columns = read_tracks(parquet)
    track_strings = columns["track_id"].astype(str)
    track_ids = integer_track_ids(sorted(set(track_strings.tolist())))
    focal_track = str(columns["focal_track_id"][0])
    if focal_track not in track_ids:
        raise ValueError(f"{parquet}: focal track {focal_track!r} has no rows")
    tracks = sorted(track_ids, key=track_ids.get)
    row_of = {track: row for row, track in enumerate(tracks)}
    rows = np.array([row_of[track] for track in track_strings])
    steps = columns["timestep"]
    if len(np.unique(rows * NUM_STEPS + steps)) != len(rows):
        raise ValueError(f"{parquet}: a track has two rows for one timestep")
    states = np.zeros((len(tracks), NUM_STEPS, 5))
    present = np.zeros((len(tracks), NUM_STEPS), dtype=bool)
    state_columns = ("position_x", "position_y", "velocity_x", "velocity_y", "heading")
    states[rows, steps] = np.stack([columns[name] for name in state_columns], axis=1)
    present[rows, steps] = True
    return _ScenarioFile(
        parquet=parquet,
        scenario_id=str(columns["scenario_id"][0]),
        city=str(columns["city"][0]),
        focal_track=focal_track,
        track_ids=track_ids,
        row_of=row_of,
        states=states,
        present=present,
        object_type=dict(zip(track_strings.tolist(), columns["object_type"].astype(str).tolist())),
        category=dict(zip(track_strings.tolist(), columns["object_category"].tolist())),
    )


def _kept_tracks(file: _ScenarioFile, agent_types: tuple[str, ...]) -> list[str]:
    """The tracks kept as agents, in the Scene's order: focal, AV, then the others by id; ValueError unless the focal
    track is observed at ``CURRENT_STEP``."""
    focal_track, row_of, object_type = file.focal_track, file.row_of, file.object_type

    def keep(track: str) -> bool:
        observed = file.present[row_of[track], CURRENT_STEP]
        return observed and (track in (focal_track, AV_TRACK_ID) or object_type[track] in agent_types)

    if not file.present[row_of[focal_track], CURRENT_STEP]:
        raise ValueError(f"{file.parquet}: focal track {focal_track!r} is not observed at step {CURRENT_STEP}")
    others = [track for track in row_of if track not in (focal_track, AV_TRACK_ID) and keep(track)]
    return [focal_track] + ([AV_TRACK_ID] if AV_TRACK_ID in file.track_ids and keep(AV_TRACK_ID) else []) + others


def _full_futures(file: _ScenarioFile, kept: list[str], kept_rows: np.ndarray, stride: int) -> dict[int, np.ndarray]:
    """Agent id -> future positions at the Scene's step, for each kept track present at every one of them (none in a
    test-split file)."""
    future_index = np.arange(CURRENT_STEP + stride, NUM_STEPS, stride)
    futures = {}
    for track, row in zip(kept, kept_rows):
        if file.present[row, future_index].all():
            future = file.states[row, future_index, :2]
            if not np.all(np.isfinite(future)):
                raise ValueError(f"{file.parquet}: track {track!r} has NaN or infinite future positions")
            futures[file.track_ids[track]] = future
    return futures


def _lanes_around(map_json: Path, lane_types: tuple[str, ...], spacing: float, centre: np.ndarray, radius: float) -> list[Lane]:
    """The map's lanes of ``lane_types`` cropped to the disc (``Lane.crop``), those left with at least two points."""
    lanes = []
    for lane in read_lanes(map_json, lane_types, spacing):
        cropped = lane.crop(centre, radius)
        if cropped is not None and len(cropped.centerline) >= 2:  # a lone point has no direction
            lanes.append(cropped)
    return lanes


def load_scenario(
    folder_or_parquet: str | Path,
    history_steps: int = 10,
    dt: float = SOURCE_DT,
    lane_range: float = 150.0,
    lane_spacing: float = 1.0,
    agent_types: tuple[str, ...] = DYNAMIC_TYPES,
    lane_types: tuple[str, ...] = DEFAULT_LANE_TYPES,
) -> Av2Scenario:
    """Load one AV2 scenario as a Scene at the last observed step (49) and its future.

    :param folder_or_parquet: the scenario folder, or its ``scenario_<id>.parquet`` (the map JSON
        is found beside it)
    :param history_steps: H, past steps in the Scene's history (current step excluded)
    :param dt: the Scene's step [s], a whole multiple of 0.1 s
    :param lane_range: keep lane points within this distance of every kept agent [m] (the Scene's
        ``lane_region``: around the focal agent, out to the farthest agent plus this)
    :param lane_spacing: distance between centerline points [m]
    :param agent_types: AV2 object types to keep as agents (the focal agent and AV are always kept)
    :param lane_types: AV2 lane types to keep
    :return: the scenario
    """
    stride = _stride(history_steps, dt, lane_range)
    parquet, map_json = scenario_files(folder_or_parquet)
    file = _read_scenario_file(parquet)
    track_ids, object_type = file.track_ids, file.object_type
    kept = _kept_tracks(file, agent_types)
    kept_rows = np.array([file.row_of[track] for track in kept])

    history_index = CURRENT_STEP - stride * np.arange(history_steps, -1, -1)
    valid = file.present[np.ix_(kept_rows, history_index)]
    history = np.where(valid[..., None], file.states[np.ix_(kept_rows, history_index)], 0.0)
    futures = _full_futures(file, kept, kept_rows, stride)

    focal_position = file.states[file.row_of[file.focal_track], CURRENT_STEP, :2]
    # Around the focal agent, out to the farthest kept agent plus lane_range: every agent is covered.
    region = float(np.max(np.linalg.norm(history[:, -1, :2] - focal_position, axis=1))) + lane_range
    ego_track = AV_TRACK_ID if AV_TRACK_ID in kept else file.focal_track
    scene = Scene(
        time=CURRENT_STEP * SOURCE_DT,
        dt=stride * SOURCE_DT,
        agent_ids=np.array([track_ids[track] for track in kept], dtype=np.int64),
        ego_id=track_ids[ego_track],
        history=history,
        valid=valid,
        size=np.array([DEFAULT_SIZES.get(object_type[track], FALLBACK_SIZE) for track in kept], dtype=float),
        lanes=_lanes_around(map_json, lane_types, lane_spacing, focal_position, region),
        lane_region=(focal_position, region),
    )
    return Av2Scenario(
        scenario_id=file.scenario_id,
        city=file.city,
        scene=scene,
        focal_id=track_ids[file.focal_track],
        futures=futures,
        track_ids=track_ids,
        object_types={track_ids[track]: object_type[track] for track in kept},
        object_categories={track_ids[track]: int(file.category[track]) for track in kept},
    )
