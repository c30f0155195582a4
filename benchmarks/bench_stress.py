"""Benchmark: wall time of ``hoflon stress`` per plant and level, beside the nominal plant (JSON).

For each plant and level, runs :func:`hoflon_cli.jobs.stress.stress` on a store holding the
plant's models (``make reproduce`` makes one) and times every strategy (from its progress bar's
start to its end). The baseline, in the same run, is the same strategies on the nominal plant
(level ``nominal``: the same episode loop with nothing perturbed) over ``--baseline-episodes``
episodes; ``ratio_per_episode`` is the stress run's wall time per episode divided by the
baseline's. The stress artifacts are committed to the store (a report then shows them), and the
summary's medians are printed beside the times. Without ``--store`` the models are made here
first, in a temporary store (20 runs, the ``small`` training profile: the times are the episode
loop's, the rewards mean little).

Usage::

    .venv/bin/python benchmarks/bench_stress.py --store artifacts --plants paper \\
        --levels medium hard --episodes 100 --jobs 2 --supervised
    .venv/bin/python benchmarks/bench_stress.py --store artifacts --plants poly \\
        --levels medium --oracle-episodes 10
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _timer(times: dict[str, float]) -> Any:
    @contextlib.contextmanager
    def factory(label: str, total: int) -> Iterator[Any]:
        started = time.perf_counter()
        yield lambda n=1: None
        times[label.rsplit(": ", 1)[-1]] = time.perf_counter() - started

    return factory


def _run(store: Any, plant: Any, level: str, episodes: int, args: Any) -> dict[str, Any]:
    from hoflon_cli.jobs.stress import parse_policies, stress

    times: dict[str, float] = {}
    started = time.perf_counter()
    result = stress(
        store, plant, level,
        policies=parse_policies(args.policies, args.supervised), episodes=episodes,
        seed=args.seed, jobs=args.jobs, oracle_episodes=args.oracle_episodes,
        progress=_timer(times), tag=None,
    )  # fmt: skip
    wall = time.perf_counter() - started
    medians = {
        name: (entry.get("reward") or {}).get("median")
        for name, entry in result.summary["strategies"].items()
    }
    return {
        "artifact": result.artifact.id,
        "episodes": episodes,
        "wall_s": round(wall, 2),
        "strategy_s": {k: round(v, 2) for k, v in times.items()},
        "median_reward": medians,
    }


def _train_small(root: Path, plants: list[str]) -> None:
    from hoflon_cli.jobs.data import generate
    from hoflon_cli.jobs.plants import resolve_plant
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.jobs.train import train

    store = open_store(root)
    for name in plants:
        plant = resolve_plant(name)
        generate(store, plant, runs=20, seed=0)
        for kind in ("critic", "aae", "iql"):
            train(store, plant, kind, profile="small", seed=0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, default=None)
    parser.add_argument("--plants", nargs="+", default=["paper", "poly"])
    parser.add_argument("--levels", nargs="+", default=["medium", "hard"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--baseline-episodes", type=int, default=20)
    parser.add_argument("--policies", default=None)
    parser.add_argument("--supervised", action="store_true")
    parser.add_argument("--oracle-episodes", type=int, default=None)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from hoflon_cli.jobs.plants import resolve_plant
    from hoflon_cli.jobs.store import open_store

    scratch = None
    if args.store is None:
        import tempfile

        scratch = tempfile.TemporaryDirectory(prefix="bench_stress_")
        args.store = Path(scratch.name)
        _train_small(args.store, args.plants)
    store = open_store(args.store)
    out: dict[str, Any] = {"episodes": args.episodes, "jobs": args.jobs, "plants": {}}
    for name in args.plants:
        plant = resolve_plant(name, args.store)
        baseline = _run(store, plant, "nominal", args.baseline_episodes, args)
        entry: dict[str, Any] = {"nominal": baseline, "levels": {}}
        per_episode = baseline["wall_s"] / baseline["episodes"]
        for level in args.levels:
            run = _run(store, plant, level, args.episodes, args)
            run["ratio_per_episode"] = round(run["wall_s"] / run["episodes"] / per_episode, 3)
            entry["levels"][level] = run
        out["plants"][name] = entry
    out["load_average"] = list(os.getloadavg())
    out["models"] = "trained here (small)" if scratch is not None else str(args.store)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
