"""The scale-out figures of BENCHMARKS.md ("Scale-out"), measured on this machine.

- the same 20-episode `drive` sweep (highway, TNT-MPC, seeds 1000+) with the local pool and with
  a local Ray, at 1 and 2 workers: episodes per minute over the whole command's wall clock, Ray's
  start and stop included, and whether the reports agree episode by episode;
- training throughput (windows per second, the batches alone) with 1 process at 1 and 2 torch
  threads and with 2 DistributedDataParallel processes of 1 thread.

Run it on a quiet machine; every run is recorded as it ends and a rerun skips the finished ones:

    python scripts/scaling.py --json docs/results/scaling.json [--work runs/scaling] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tnt_plan.evaluate.timing import machine_summary
from tnt_plan.io import write_json

DRIVE = ["drive", "--scenario", "highway", "--episodes", "20", "--seed", "1000", "--predictor", "tnt", "--quiet"]
TRAIN_DATA = ["generate", "--scenario", "highway", "--workers", "2", "--quiet"]
TRAIN = ["train", "--epochs", "3", "--stride", "5", "--max-windows", "3000", "--quiet"]
TRAINING = {"1 process, 1 thread": ["--threads", "1"], "1 process, 2 threads": ["--threads", "2"],
            "2 DDP processes, 1 thread each": ["--threads", "1", "--nproc", "2"]}  # fmt: skip


def tnt_plan(*args, cwd: Path) -> float:
    """Run one tnt-plan command; its wall clock in seconds."""
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "tnt_plan.cli", *map(str, args)], check=True, cwd=cwd, stdout=subprocess.DEVNULL,
                   env={**os.environ, "SDL_VIDEODRIVER": "offscreen"})  # fmt: skip
    return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--work", type=Path, default=Path("runs/scaling"))
    parser.add_argument("--repeats", type=int, default=3, help="runs of each drive setting, interleaved")
    parser.add_argument("--settings", nargs="+", default=["local:1", "ray:1", "local:2", "ray:2"], help="drive settings ENGINE:WORKERS")
    args = parser.parse_args()
    work = args.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    results = json.loads(args.json.read_text()) if args.json.exists() else {"drive": {}, "train": {}}
    results["machine"] = machine_summary()

    def save():
        write_json(args.json, results, indent=1)

    settings = [(engine, int(workers)) for engine, workers in (setting.split(":") for setting in args.settings)]
    for repeat in range(args.repeats):
        for engine, workers in settings:
            name = f"{engine}, {workers} worker{'s' if workers > 1 else ''}"
            runs = results["drive"].setdefault(name, [])
            if len(runs) > repeat:
                continue
            folder = work / f"drive_{engine}_{workers}_{repeat}"
            folder.mkdir(exist_ok=True)
            (folder / "report.json").unlink(missing_ok=True)
            (folder / "report.json.partial").unlink(missing_ok=True)
            seconds = tnt_plan(*DRIVE, "--engine", engine, "--workers", workers, "--json", "report.json", cwd=folder)
            runs.append({"seconds": round(seconds, 2), "episodes_per_minute": round(20 * 60 / seconds, 2)})
            print(f"drive, {name}, run {repeat + 1}: {seconds:.1f} s", flush=True)
            save()
    reports = [json.loads(p.read_text())["episodes"] for p in sorted(work.glob("drive_*/report.json"))]
    results["drive_reports_agree"] = all(r == reports[0] for r in reports)
    for name, runs in results["drive"].items():
        results.setdefault("drive_median_episodes_per_minute", {})[name] = float(np.median([r["episodes_per_minute"] for r in runs]))
    save()

    data = work / "train_data"
    if not (data / "manifest.json").exists():
        tnt_plan(*TRAIN_DATA, "--episodes", 3, "--seed", 0, "--out", data, cwd=work)
        tnt_plan(*TRAIN_DATA, "--episodes", 1, "--seed", 1, "--out", work / "val_data", cwd=work)
    for name, extra in TRAINING.items():
        if name in results["train"]:
            continue
        out = work / f"train_{len(results['train'])}.pt"
        for stale in work.glob(f"{out.name}*"):
            stale.unlink()
        tnt_plan(*TRAIN, "--data", data, "--val", work / "val_data", "--out", out, *extra, cwd=work)
        history = json.loads(Path(f"{out}.history.json").read_text())["history"]
        rates = [h["samples_per_second"] for h in history]
        results["train"][name] = {"samples_per_second": rates, "median": float(np.median(rates))}
        print(f"train, {name}: {np.median(rates):.0f} windows/s", flush=True)
        save()
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
