"""The true-model oracle: solve time per step, reward, and the CSTR's horizon check (JSON).

For each plant, runs the oracle (package ``[oracle]`` defaults) on a few evaluation episodes in
one lockstep batch and reports:

* ``solve_ms_per_episode_step``: the step's planning wall time shared over the batch's episodes
  (the amortised cost, as logged in ``solve_ms``), p50 / p95 / max / mean;
* ``solve_ms_per_plan``: the step's wall time divided by the number of distinct plans solved
  (episodes with identical planning inputs are solved once; on the CSTR all are identical);
* the cumulative reward (mean, std, min, max) and the noise-free plan value at k = 0.

For the CSTR it also repeats the run with other window lengths (``--horizons``), to show that
the receding horizon (and its move blocking) is long enough: a longer window should not earn
materially more.

Usage::

    .venv/bin/python benchmarks/bench_oracle.py                      # both plants, 4 episodes
    .venv/bin/python benchmarks/bench_oracle.py --plants poly --horizons 8 16 32
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import Any

import numpy as np


def _percentiles(values: np.ndarray) -> dict[str, float]:
    return {
        "p50": float(np.percentile(values, 50)),
        "p95": float(np.percentile(values, 95)),
        "max": float(np.max(values)),
        "mean": float(np.mean(values)),
    }


def run(plant: str, episodes: int, seed: int, **overrides: Any) -> dict[str, Any]:
    """Evaluate the oracle on ``episodes`` evaluation episodes; timing and reward summary."""
    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.control.oracle import OracleConfig, OracleController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.plants import get_plant

    definition = get_plant(plant)
    spec = definition.spec
    config = dataclasses.replace(load_config(OracleConfig, definition, "oracle"), **overrides)
    started = time.perf_counter()
    rollout = evaluate(definition, OracleController(definition, config), episodes, seed)
    wall = time.perf_counter() - started
    frame = rollout.frame
    per_step = frame.groupby("step").agg(
        solve_ms=("solve_ms", "first"), unique=("unique_plans", "first")
    )
    step_wall_ms = per_step["solve_ms"].to_numpy() * episodes
    reward = rollout.episodes["cumulative_reward"].to_numpy()
    return {
        "plant": spec.id,
        "episodes": episodes,
        "seed": seed,
        "config": config_to_dict(config),
        "wall_seconds": wall,
        "solve_ms_per_episode_step": _percentiles(per_step["solve_ms"].to_numpy()),
        "solve_ms_per_plan": _percentiles(step_wall_ms / per_step["unique"].to_numpy()),
        "distinct_plans_per_step": float(per_step["unique"].mean()),
        "cumulative_reward": {
            "mean": float(reward.mean()),
            "std": float(reward.std()),
            "min": float(reward.min()),
            "max": float(reward.max()),
        },
        "plan_value_k0": float(frame.loc[frame.step == 0, "plan_value"].mean()),
        "plans_kept_from_previous_step": float((frame["plan_source"] == 1).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", nargs="+", default=["poly", "paper"])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--horizons", type=int, nargs="*", default=[32], help="extra CSTR window lengths"
    )
    args = parser.parse_args()
    from threadpoolctl import threadpool_limits

    out: dict[str, Any] = {"benchmark": "oracle", "runs": []}
    with threadpool_limits(1):
        for plant in args.plants:
            out["runs"].append(run(plant, args.episodes, args.seed))
            if plant == "poly":
                for horizon in args.horizons:
                    out["runs"].append(run(plant, args.episodes, args.seed, horizon=horizon))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
