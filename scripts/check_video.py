"""Check a closed-loop video: it exists, has at least N frames, and no frame's rendering is blank.

    python scripts/check_video.py runs/closed_loop.gif --frames 30

.ci/run runs it after the README's demo command, so a demo that fails or draws blank frames
(SDL's "dummy" driver, a broken SDL_VIDEODRIVER) cannot land.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import imageio.v3 as iio

from tnt_plan.evaluate.report.video import blank_frames


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("video", type=Path)
    parser.add_argument("--frames", type=int, default=1, help="the fewest frames expected")
    args = parser.parse_args()
    if not args.video.is_file():
        print(f"check_video: {args.video} was not written", file=sys.stderr)
        return 1
    frames = iio.imread(args.video, index=None)
    blank = blank_frames(frames)
    if len(frames) < args.frames or blank:
        print(f"check_video: {args.video} has {len(frames)} frames (expected >= {args.frames}), blank: {blank[:10] or 'none'}", file=sys.stderr)
        return 1
    print(f"check_video: {args.video}: {len(frames)} frames of {frames.shape[2]} x {frames.shape[1]}, none blank")
    return 0


if __name__ == "__main__":
    sys.exit(main())
