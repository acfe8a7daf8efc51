"""Training's own validation figures (``predictor.train.evaluate``), per folder and over all of them.

    python scripts/validation_by_folder.py --weights predictor/weights/tnt_highway.pt runs/tnt_scene.pt \
        --data data/val/highway data/val/merge data/val/roundabout data/val/intersection data/val/exit

The windows are the ones training validates on (stride 5, at most 20,000 per folder, the cached
features). For choosing between trained weights on the validation split; never on the test split.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from predictor.data import TrainingSet
from predictor.tnt import TNT
from predictor.train import evaluate
from predictor.data import windows_training_set
from tnt_plan.highway.dataset import WindowDataset
from tnt_plan.io import write_json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", nargs="+", required=True)
    parser.add_argument("--data", nargs="+", required=True, help="episode folders (the validation split)")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args()
    report = {}
    for weights in args.weights:
        model = TNT(weights)
        sets = {folder: windows_training_set(WindowDataset.for_predictor(Path(folder), model.config), model.config, stride=5, max_windows=20000, progress=False) for folder in args.data}
        rows = {folder: evaluate(model, data) for folder, data in sets.items()}
        rows["all"] = evaluate(model, TrainingSet.concatenate(list(sets.values())))
        report[weights] = rows
        for folder, row in rows.items():
            print(f"{weights}  {folder:28s} minFDE_6 {row['min_fde_k6']:.3f}  MR_6 {100 * row['miss_rate_k6']:5.2f} %  "
                  f"minFDE_1 {row['min_fde_k1']:.3f}  MR_1 {100 * row['miss_rate_k1']:4.1f} %")
    if args.json:
        write_json(args.json, report, indent=1)


if __name__ == "__main__":
    main()
