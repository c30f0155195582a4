"""Benchmark: wall time of generate_dataset (100 runs per plant) at jobs=1 and jobs=2.

Also reports the historical statistics of the generated data (docs/method.md §7) and, for comparison,
the time of the poly BDF reference integrator on a few runs. Prints one JSON object.

Usage: .venv/bin/python benchmarks/bench_generate.py [--runs 100] [--seed 0] [--bdf-runs 2]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import pandas as pd

from hoflon_cli.data.generate import generate_dataset
from hoflon_cli.plants import get_plant

__all__ = ["main"]


def _stats(frame: pd.DataFrame, plant: str) -> dict:
    spec = get_plant(plant).spec
    groups = frame.groupby("run_id")
    cum = groups["reward"].sum()
    rmse = groups[list(spec.errors)].apply(lambda g: np.sqrt((g**2).mean()))
    return {
        "cumulative_reward_mean": float(cum.mean()),
        "cumulative_reward_std": float(cum.std()),
        "best_run": int(cum.idxmax()),
        "best_run_reward": float(cum.max()),
        "rmse_mean": {k: float(v) for k, v in rmse.mean().items()},
        "rmse_std": {k: float(v) for k, v in rmse.std().items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--bdf-runs", type=int, default=2, help="poly runs timed with BDF (0: skip)"
    )
    args = parser.parse_args()

    out: dict = {"runs": args.runs, "seed": args.seed}
    for plant in ("poly", "paper"):
        times, frames = {}, {}
        for jobs in (1, 2):
            start = time.perf_counter()
            frames[jobs] = generate_dataset(plant, args.runs, args.seed, jobs=jobs).frame
            times[jobs] = time.perf_counter() - start
        out[plant] = {
            "seconds_jobs1": round(times[1], 3),
            "seconds_jobs2": round(times[2], 3),
            "speedup_jobs2": round(times[1] / times[2], 3),
            "identical_frames": bool(frames[1].equals(frames[2])),
            "historical": _stats(frames[1], plant),
        }
    if args.bdf_runs > 0:
        start = time.perf_counter()
        generate_dataset("poly", args.bdf_runs, args.seed, plant_params={"integrator": "bdf"})
        per_run = (time.perf_counter() - start) / args.bdf_runs
        out["poly"]["bdf_reference_seconds_per_run"] = round(per_run, 3)
        out["poly"]["bdf_reference_seconds_estimated_100_runs"] = round(100 * per_run, 1)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
