"""``TNT().predict`` on a fixed set of scenes, recorded once and compared bit for bit: the harness of changes to the
predictor that mean to move nothing (issue 43's speed work).

    python scripts/predict_fixture.py record /tmp/forecasts.npz   # on the commit before
    python scripts/predict_fixture.py check /tmp/forecasts.npz    # on the tree after: exit 1 on any difference

The scenes: ``speed_side_by_side``'s ``predict`` measurement (the scoreboard's highway, seeds 1000 and 1001, the 16
vehicles nearest the coasting ego, one model for all steps), then every other scenario's first seeds stepped with a
zero action, every agent predicted, by the same model and, at a few steps, by a fresh one (cold caches) and by one
that explains its targets. Every array of every forecast (trajectories, probabilities, position_std, the target
selection) and each agent's road context must be equal to the last bit.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed_side_by_side import coasting_scenes, loop_config, nearest  # noqa: E402

OTHERS = {"intersection": (0, 1, 2), "roundabout": (0, 1), "merge": (0,), "exit": (0,), "u-turn": (0,)}
OTHER_STEPS = range(1, 41)  # every one predicted; at FRESH_STEPS also by a fresh model and an explaining one
FRESH_STEPS = (20, 30, 40)


def _store(out: dict, name: str, forecasts: dict, contexts: dict) -> None:
    out[f"{name}/agents"] = np.array(list(forecasts), dtype=np.int64)
    out[f"{name}/contexts"] = np.array([contexts[a] for a in forecasts], dtype=np.int64)
    for agent, forecast in forecasts.items():
        out[f"{name}/{agent}/trajectories"] = forecast.trajectories
        out[f"{name}/{agent}/probabilities"] = forecast.probabilities
        out[f"{name}/{agent}/dt"] = np.array(forecast.dt)
        if forecast.position_std is not None:
            out[f"{name}/{agent}/position_std"] = forecast.position_std
        selection = forecast.target_selection
        if selection is not None:
            for field in ("candidates", "candidate_probabilities", "targets", "target_probabilities"):
                out[f"{name}/{agent}/selection/{field}"] = getattr(selection, field)


def forecasts() -> dict[str, np.ndarray]:
    """Every forecast of the fixed scenes, flattened to named arrays."""
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    from predictor.tnt import TNT
    from tnt_plan.highway import SceneRecorder, make_env

    out: dict[str, np.ndarray] = {}
    model = TNT()
    for seed, step, scene in coasting_scenes(loop_config("highway")):  # exactly as speed_side_by_side's predict
        _store(out, f"highway/{seed}/{step}", *model.predict_with_context(scene, nearest(scene)))
    explaining = TNT(explain_targets=True)
    for scenario, seeds in OTHERS.items():
        for seed in seeds:
            env = make_env(scenario, seed=seed, **loop_config(scenario))
            recorder = SceneRecorder()
            recorder.reset(env)
            for step in OTHER_STEPS:
                _, _, done, truncated, _ = env.step(np.zeros(2, dtype=np.float32))
                recorder.record(env)
                scene = recorder.scene()
                name = f"{scenario}/{seed}/{step}"
                _store(out, name, *model.predict_with_context(scene))
                _store(out, f"{name}/near", *model.predict_with_context(scene, nearest(scene, 4)))
                if step in FRESH_STEPS:
                    _store(out, f"{name}/fresh", *TNT().predict_with_context(scene))
                    _store(out, f"{name}/explained", *explaining.predict_with_context(scene))
                if done or truncated:
                    break
            env.close()
    return out


def compare(recorded: dict[str, np.ndarray], now: dict[str, np.ndarray]) -> list[str]:
    """What differs between two ``forecasts()`` (names missing on either side, shapes, dtypes, any bit)."""
    problems = [f"missing now: {name}" for name in recorded if name not in now]
    problems += [f"new: {name}" for name in now if name not in recorded]
    for name in recorded:
        if name not in now:
            continue
        a, b = recorded[name], now[name]
        if a.shape != b.shape or a.dtype != b.dtype:
            problems.append(f"{name}: {a.dtype}{a.shape} recorded, {b.dtype}{b.shape} now")
        elif a.tobytes() != b.tobytes():
            difference = np.abs(a.astype(float) - b.astype(float)).max() if a.dtype.kind in "fiu" else "?"
            problems.append(f"{name}: differs (max |difference| {difference})")
    return problems


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("record", "check"))
    parser.add_argument("path", type=Path)
    args = parser.parse_args(argv)
    now = forecasts()
    if args.action == "record":
        np.savez_compressed(args.path, **now)
        print(f"recorded {len(now)} arrays to {args.path}")
        return 0
    with np.load(args.path) as data:
        recorded = {name: data[name] for name in data.files}
    problems = compare(recorded, now)
    for problem in problems[:20]:
        print(problem)
    print(f"{len(recorded)} arrays recorded, {len(problems)} differences")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
