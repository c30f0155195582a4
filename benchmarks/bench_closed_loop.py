"""Benchmark: wall time of 100 HOFLON evaluation episodes per plant (closed loop), as JSON.

Runs :func:`hoflon_cli.evaluate.closed_loop.evaluate` with the shipped ``[control]`` settings (or
``--config``) on the evaluation seed streams, exactly as ``hoflon control --policy hoflon``
does, and reports the wall time, the reward, the solve time per step and the load average.
``--compare-portfolio N`` also runs the authors' portfolio on the first N of the same episodes
and the fast solver on those N alone, so the mean rewards on identical seeds can be compared
(the portfolio takes seconds per step: keep N small). ``--compare-backends N`` runs the first N
episodes with each critic backend (``[control] critic_backend``: "compiled", the reduced trees,
and "xgboost", today's path) and reports whether the rewards and every action are identical
(``actions_sha256`` hashes all actions taken), with both wall times. ``--compare-reference N``
runs the first N episodes twice more: on the shipped path, and on the reference path every part
of which has a faster replacement now (the critic through XGBoost's own calls and, on the CSTR,
the NumPy integrator ``extrapolation-numpy``), with the ratio of the wall times and whether the
actions are identical.

Usage::

    .venv/bin/python benchmarks/bench_closed_loop.py --plant paper --models DIR --jobs 2
    .venv/bin/python benchmarks/bench_closed_loop.py --plant poly --small --episodes 4
    .venv/bin/python benchmarks/bench_closed_loop.py --plant paper --models DIR --episodes 1 \
        --jobs 1 --compare-backends 1

``--models DIR`` expects ``DIR/data.parquet``, ``DIR/critic`` and ``DIR/aae``; without it the
models are trained here (``--small``: the small profile) as in ``bench_solvers.py``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_solvers import _models  # noqa: E402  (shared model loading / training)

__all__ = ["main", "run"]


def _summary(rollout: Any, wall: float, actions: Any = ()) -> dict[str, Any]:
    episodes = rollout.episodes
    reward = episodes["cumulative_reward"].to_numpy()
    solve = rollout.frame["solve_ms"].to_numpy() if "solve_ms" in rollout.frame else np.zeros(1)
    taken = rollout.frame[list(actions)].to_numpy(np.float64)
    return {
        "actions_sha256": hashlib.sha256(np.ascontiguousarray(taken).tobytes()).hexdigest(),
        "wall_seconds": wall,
        "n_episodes": int(len(episodes)),
        "n_not_ok": int((episodes["status"] != "ok").sum()),
        "reward_mean": float(reward.mean()),
        "reward_std": float(reward.std()),
        "reward_per_episode": [float(r) for r in reward],
        "solve_ms_p50": float(np.percentile(solve, 50)),
        "solve_ms_p95": float(np.percentile(solve, 95)),
    }


def run(
    plant: str,
    config: Any,
    critic: Any,
    aae: Any,
    episodes: int,
    jobs: int,
    plant_params: dict[str, Any] | None = None,
) -> dict:
    """Time ``episodes`` HOFLON evaluation episodes (seed 0) with ``config``."""
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.plants import get_plant

    definition = get_plant(plant)
    controller = HoflonController(definition, critic, aae, config)
    started = time.perf_counter()
    rollout = evaluate(definition, controller, episodes, 0, jobs=jobs, plant_params=plant_params)
    return _summary(rollout, time.perf_counter() - started, definition.spec.action_names)


def main() -> None:
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.plants import get_plant

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plant", choices=["poly", "paper"], action="append")
    parser.add_argument("--models", type=Path, help="directory with data.parquet, critic/, aae/")
    parser.add_argument("--small", action="store_true", help="train with the small profile")
    parser.add_argument("--n-runs", type=int, default=100, help="dataset size when training")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--config", type=Path, help="TOML with a [control] table")
    parser.add_argument("--profile", help="named settings overlay of the package (e.g. fast)")
    parser.add_argument(
        "--compare-portfolio", type=int, default=0, metavar="N", help="episodes for the portfolio"
    )
    parser.add_argument(
        "--compare-backends",
        type=int,
        default=0,
        metavar="N",
        help="also run the first N episodes with each critic backend (compiled, xgboost)",
    )
    parser.add_argument(
        "--compare-reference",
        type=int,
        default=0,
        metavar="N",
        help="also run the first N episodes on the shipped and on the reference path",
    )
    args = parser.parse_args()
    out = []
    for plant in args.plant or ["poly", "paper"]:
        models = args.models if len(args.plant or []) == 1 else None
        _, critic, aae, source = _models(plant, models, args.small, args.n_runs)
        config = load_config(
            ControlConfig, get_plant(plant), "control", path=args.config, profile=args.profile
        )
        result: dict[str, Any] = {
            "plant": plant,
            "models": source,
            "jobs": args.jobs,
            "profile": args.profile,
            "cpu_count": os.cpu_count(),
            "load_average_before": list(os.getloadavg()),
            "fast": run(plant, config, critic, aae, args.episodes, args.jobs),
        }
        if args.compare_portfolio:
            n = args.compare_portfolio
            portfolio = replace(config, solver="portfolio")
            result["same_seeds"] = {
                "episodes": n,
                "fast": run(plant, config, critic, aae, n, args.jobs),
                "portfolio": run(plant, portfolio, critic, aae, n, args.jobs),
            }
        if args.compare_backends:
            n = args.compare_backends
            runs = {
                name: run(plant, replace(config, critic_backend=name), critic, aae, n, args.jobs)
                for name in ("compiled", "xgboost")
            }
            fast, slow = runs["compiled"], runs["xgboost"]
            result["backends"] = {
                "episodes": n,
                **runs,
                "identical_rewards": fast["reward_per_episode"] == slow["reward_per_episode"],
                "identical_actions": fast["actions_sha256"] == slow["actions_sha256"],
                "wall_ratio": slow["wall_seconds"] / fast["wall_seconds"],
                "solve_p50_ratio": slow["solve_ms_p50"] / fast["solve_ms_p50"],
            }
        if args.compare_reference:
            n = args.compare_reference
            params = {"integrator": "extrapolation-numpy"} if plant == "poly" else None
            shipped = run(plant, config, critic, aae, n, args.jobs)
            reference = run(
                plant, replace(config, critic_backend="xgboost"), critic, aae, n, args.jobs, params
            )
            result["reference"] = {
                "episodes": n,
                "shipped": shipped,
                "reference": reference,
                "reference_plant_params": params,
                "identical_rewards": shipped["reward_per_episode"]
                == reference["reward_per_episode"],
                "identical_actions": shipped["actions_sha256"] == reference["actions_sha256"],
                "wall_ratio": reference["wall_seconds"] / shipped["wall_seconds"],
            }
        result["load_average_after"] = list(os.getloadavg())
        out.append(result)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
