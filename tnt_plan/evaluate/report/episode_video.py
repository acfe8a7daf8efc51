"""An episode's video, as the closed loop's frame callback: ``Video`` is what an ``EpisodeTask`` carries as its
``video`` (it draws each step's frame with ``video.draw_frame`` and saves them with ``video.save_video`` when the
episode ends), and ``VideoFolder`` names one ``Video`` per episode of a drive. Both are small frozen dataclasses, so a
task pickles into the process that runs its episode (``tnt_plan.engines``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tnt_plan.evaluate.report.video import check_explain, draw_frame, save_frame, save_video


@dataclass(frozen=True)
class Video:
    """The video of one episode.

    :param path: the GIF or MP4 to write
    :param explain: whose TNT target selection to draw: "nearest" (to the ego), "all", "none" or an agent id
    :param snapshot: also write the last frame here as a PNG
    """

    path: str
    explain: str = "nearest"
    snapshot: str | None = None

    def __post_init__(self) -> None:
        check_explain(self.explain)  # here, before any episode, not in a worker at the first frame

    def draw(self, env, plan, *, predictor: str, fallbacks: int, agents: dict, tree: bool) -> np.ndarray:
        """The frame of this step: the scene planned on and its plan, before the action is taken."""
        return draw_frame(env, plan, predictor=predictor, fallbacks=fallbacks, explain=self.explain, agents=agents, tree=tree)

    def save(self, frames: list[np.ndarray]) -> None:
        save_video(frames, self.path)
        if self.snapshot:
            save_frame(frames[-1], self.snapshot)


@dataclass(frozen=True)
class VideoFolder:
    """One video per episode in ``folder``: ``VideoFolder(folder)(name)`` is the ``Video`` ``folder/name.<format>``."""

    folder: str
    format: str = "gif"

    def __post_init__(self) -> None:  # refused before any episode, not after the first one has driven
        if Path(self.folder).exists() and not Path(self.folder).is_dir():
            raise ValueError(f"the video folder {self.folder} is a file; name a folder, one video per episode goes into it")

    def __call__(self, name: str) -> Video:
        return Video(str(Path(self.folder) / f"{name}.{self.format}"))
