"""Benchmark: scoring candidates with the critic, XGBoost against the compiled paths (JSON).

For each plant, with its full-size critic (``--models DIR``, or trained here on a 100-run
dataset; ``--small``: the small profile), on recorded states of the dataset:

- ``xgboost``: ``booster.inplace_predict`` on the candidates' full rows (one thread);
- ``walker``: the compiled walk over the full trees (:meth:`CriticTrees.predict`);
- ``reduced``: the trees reduced once for the state (``reduce_ms``), then the candidates scored
  on the reduced trees (``score_ms``); ``total_ms`` is both.

Rows are candidate actions of ONE recorded state (as in a decision): 1, 300 and 3 000 of them,
uniform in the action box with a tenth on the bounds. Each figure is the median over
``--states`` states of the fastest of ``--repeats`` runs, beside the load average. Every path's
values are compared with XGBoost's (``bit_identical``: all float32 outputs equal).

Usage::

    .venv/bin/python benchmarks/bench_critic.py --plant paper --models DIR
    .venv/bin/python benchmarks/bench_critic.py --small
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_solvers import _models, _states  # noqa: E402  (shared model loading / states)

ROWS = (1, 300, 3000)


def _fastest(function: Any, repeats: int) -> float:
    """Fastest of ``repeats`` calls, in ms."""
    best = np.inf
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - started)
    return 1e3 * best


def bench(plant: str, critic: Any, aae: Any, frame: Any, n_states: int, repeats: int) -> dict:
    """Scoring times of the three paths on ``n_states`` recorded states of ``frame``."""
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.control.decision import DecisionMaker
    from hoflon_cli.learn.forest import read_forest
    from hoflon_cli.plants import get_plant

    definition = get_plant(plant)
    spec = definition.spec
    booster = critic.booster_
    booster.set_param({"nthread": 1})
    started = time.perf_counter()
    forest = read_forest(booster)
    read_s = time.perf_counter() - started
    config = load_config(ControlConfig, definition, "control")
    objective = DecisionMaker(definition, critic, aae, config).objective
    trees, layout = objective.trees, objective.critic_layout
    states = _states(frame, definition, n_states, np.asarray(config.initial_action), seed=1)
    rng = np.random.default_rng(0)
    times: dict[str, dict[int, list[float]]] = {
        k: {n: [] for n in ROWS} for k in ("xgboost", "walker", "reduce", "score", "total")
    }
    identical = {k: True for k in ("walker", "reduced")}
    for i in range(n_states):
        one = [i]
        problem = objective.problem(
            states["observations"][one],
            states["errors"][one],
            states["advanced"][one],
            states["previous"][one],
            np.ones((1, 3)),
            None if states["held"] is None else states["held"][one],
        )
        base = problem._critic_base
        for n in ROWS:
            candidates = rng.uniform(spec.action_low, spec.action_high, (1, n, spec.n_actions))
            edge = rng.uniform(size=candidates.shape) < 0.1
            candidates[edge] = np.broadcast_to(spec.action_high, candidates.shape)[edge]
            rows = np.ascontiguousarray(layout.with_actions(base, candidates))
            expected = booster.inplace_predict(rows)
            walked = trees.predict(rows)
            reduced = objective.reduce(base)
            scored = reduced.score(candidates, spec.action_low, spec.action_high)[0]
            identical["walker"] &= bool(np.array_equal(walked, expected))
            identical["reduced"] &= bool(np.array_equal(scored, expected))
            low, high = spec.action_low, spec.action_high
            times["xgboost"][n].append(_fastest(lambda r=rows: booster.inplace_predict(r), repeats))
            times["walker"][n].append(_fastest(lambda r=rows: trees.predict(r), repeats))
            reduce_ms = _fastest(lambda b=base: objective.reduce(b), repeats)
            score_ms = _fastest(
                lambda c=candidates, r=reduced: r.score(c, low, high),  # noqa: B023
                repeats,
            )
            times["reduce"][n].append(reduce_ms)
            times["score"][n].append(score_ms)
            times["total"][n].append(reduce_ms + score_ms)

    def medians(key: str) -> dict[str, float]:
        return {str(n): float(np.median(times[key][n])) for n in ROWS}

    return {
        "plant": plant,
        "n_trees": int(len(forest.roots)),
        "n_nodes": int(len(forest.nodes)),
        "depth": int(forest.depth),
        "read_forest_s": read_s,
        "n_states": n_states,
        "repeats": repeats,
        "rows": list(ROWS),
        "xgboost_ms": medians("xgboost"),
        "walker_ms": medians("walker"),
        "reduced_ms": {
            "reduce": medians("reduce"),
            "score": medians("score"),
            "total": medians("total"),
        },
        "bit_identical": identical,
        "load_average": list(os.getloadavg()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plant", choices=["poly", "paper"], action="append")
    parser.add_argument("--models", type=Path, help="directory with data.parquet, critic/, aae/")
    parser.add_argument("--small", action="store_true", help="train with the small profile")
    parser.add_argument("--n-runs", type=int, default=100, help="dataset size when training")
    parser.add_argument("--states", type=int, default=10, help="recorded states per figure")
    parser.add_argument("--repeats", type=int, default=5, help="runs per state (fastest kept)")
    args = parser.parse_args()
    out = []
    for plant in args.plant or ["poly", "paper"]:
        models = args.models if args.models is not None and len(args.plant or []) == 1 else None
        frame, critic, aae, source = _models(plant, models, args.small, args.n_runs)
        result = bench(plant, critic, aae, frame, args.states, args.repeats)
        result["models"] = source
        out.append(result)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
