"""Training wall time (and quality) of the critic, the AAE and IQL on a generated dataset.

Prints one JSON object on stdout: per model the wall time in seconds and its headline metric
(critic R² on whole held-out runs, AAE test MSE, IQL policy R² per action).

Usage:
    .venv/bin/python benchmarks/bench_train.py --plant poly --n-runs 100
    .venv/bin/python benchmarks/bench_train.py --plant paper --profile small --models critic,iql
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

__all__ = ["main"]


def _imports() -> tuple[Any, Any]:
    try:
        from hoflon_cli.data.generate import generate_dataset
        from hoflon_cli.plants.registry import get_plant
    except ImportError as err:
        sys.exit(
            f"bench_train needs the dataset generator and plant registry ({err}); "
            "hoflon_cli.data.generate / hoflon_cli.plants.registry are not available yet"
        )
    return generate_dataset, get_plant


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="poly", help="poly or paper")
    parser.add_argument("--n-runs", type=int, default=100, help="runs in the generated dataset")
    parser.add_argument("--seed", type=int, default=0, help="dataset and model seed")
    parser.add_argument("--profile", default=None, help="config profile, e.g. small")
    parser.add_argument("--models", default="critic,aae,iql", help="comma-separated subset")
    parser.add_argument("--jobs", type=int, default=1, help="dataset generation workers")
    args = parser.parse_args(argv)

    generate_dataset, get_plant = _imports()
    from hoflon_cli.config import load_config
    from hoflon_cli.learn.aae import AAEConfig, train_aae
    from hoflon_cli.learn.critic import CriticConfig, train_critic
    from hoflon_cli.learn.iql import IQLConfig, train_iql

    plant = get_plant(args.plant)
    spec = plant.spec
    started = time.perf_counter()
    frame = generate_dataset(plant, args.n_runs, args.seed, jobs=args.jobs).frame
    result: dict[str, Any] = {
        "plant": spec.id,
        "n_runs": args.n_runs,
        "n_rows": len(frame),
        "profile": args.profile,
        "generate_seconds": time.perf_counter() - started,
    }
    jobs = {
        "critic": (CriticConfig, train_critic, lambda m: {"r2_holdout_runs": m["r2_holdout_runs"]}),
        "aae": (
            AAEConfig,
            train_aae,
            lambda m: {"test_mse": m["test_mse"], "test_mse_raw": m["test_mse_raw"]},
        ),
        "iql": (IQLConfig, train_iql, lambda m: {"policy_r2_holdout": m["policy_r2_holdout"]}),
    }
    for name in args.models.split(","):
        if name not in jobs:
            sys.exit(f"unknown model '{name}' (known: {', '.join(jobs)})")
        cls, train, headline = jobs[name]
        config = load_config(cls, plant, name, profile=args.profile)
        started = time.perf_counter()
        _, metrics = train(frame, spec, config, args.seed)
        result[name] = {"seconds": time.perf_counter() - started, **headline(metrics)}
        print(f"{name}: {result[name]}", file=sys.stderr, flush=True)
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
