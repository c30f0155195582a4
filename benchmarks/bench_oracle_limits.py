"""The paper-machine oracle under its move limits: reward, crossings and time per penalty weight.

Tunes :data:`hoflon_cli.control.planners.MOVE_LIMIT_WEIGHT` on validation episodes (their own
seed stream): for each weight, the oracle keeping the limits runs ``--episodes`` validation
episodes; weight ``-1`` is the oracle ignoring them (``oracle-unconstrained``) and ``0`` the rate
limit on the applied action alone. Prints one JSON object.

Usage::

    .venv/bin/python benchmarks/bench_oracle_limits.py --weights -1 0 300 1000 100000 --episodes 4
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=float, nargs="+", default=[-1.0, 0.0, 1e3, 1e5])
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import hoflon_cli.control.shooting as shooting
    from hoflon_cli.config import load_config
    from hoflon_cli.control.oracle import OracleController
    from hoflon_cli.control.planners import OracleConfig
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.plants.paper import PAPER

    base = load_config(OracleConfig, PAPER, "oracle")
    rows = []
    for weight in args.weights:
        config = dataclasses.replace(base, honour_limits=weight >= 0)
        shooting.MOVE_LIMIT_WEIGHT = max(weight, 0.0)
        started = time.perf_counter()
        run = evaluate(
            PAPER, OracleController(PAPER, config), args.episodes, args.seed,
            safety=True, purpose="validation",
        )  # fmt: skip
        table = run.episodes
        rows.append(
            {
                "weight": weight,
                "limits_kept": weight >= 0,
                "seconds": round(time.perf_counter() - started, 2),
                "reward_mean": float(table["cumulative_reward"].mean()),
                "reward_min": float(table["cumulative_reward"].min()),
                "violations": [int(v) for v in table["violations"]],
            }
        )
    out = {"plant": PAPER.id, "episodes": args.episodes, "purpose": "validation", "runs": rows}
    out["load_average"] = list(os.getloadavg())
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
