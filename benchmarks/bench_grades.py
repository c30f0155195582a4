"""Benchmark: wall times of the grade study (docs/method.md §3.6, §5.5) and how they scale.

1. Generation of the mixed dataset (``--runs-per-transition`` runs of every change, 8 held out)
   with ``--jobs 1`` and ``--jobs 2``, in a scratch store.
2. Training: the conditioned critic's, AAE's and IQL's ``train_seconds`` as their artifacts in
   ``--store`` recorded them (``make reproduce-grades`` trains them; nothing is retrained here).
3. Evaluation: ``control --transitions`` with the models of ``--artifact`` for each policy, with
   one worker, with ``--jobs 2`` and with ``--backend dask`` (a local cluster of 2 workers),
   on the same episodes; each change's mean reward must be the same in every setting
   (``same_rewards``), and the ratio is against one worker in the same run.

Every rollout it makes goes into ``--store`` (tag-free; the report's grade section shows the
newest of each strategy, so run it after the study's own rollouts, or on a copy of the store).

Usage::

    .venv/bin/python benchmarks/bench_grades.py --store artifacts --artifact grades
    .venv/bin/python benchmarks/bench_grades.py --store STORE --episodes 2 --policies pi,hoflon

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _generation(runs: int, seed: int) -> dict[str, Any]:
    from hoflon_cli.jobs.data import generate
    from hoflon_cli.plants import PAPER
    from hoflon_cli.store import ArtifactStore

    out: dict[str, Any] = {"runs_per_transition": runs}
    for jobs in (1, 2):
        with tempfile.TemporaryDirectory() as root:
            started = time.perf_counter()
            made = generate(
                ArtifactStore(Path(root)), PAPER, transitions="all", runs_per_transition=runs,
                hold_out=8, seed=seed, jobs=jobs,
            )  # fmt: skip
            out[f"jobs{jobs}_s"] = round(time.perf_counter() - started, 2)
            out["n_runs"] = int(made.metrics["n_runs"])
    out["speed_up"] = round(out["jobs1_s"] / out["jobs2_s"], 2)
    return out


def _training(store: Any, artifact: str) -> dict[str, Any]:
    from hoflon_cli.jobs.models import resolve_models
    from hoflon_cli.plants import PAPER

    models = resolve_models(store, PAPER.spec, "hoflon", artifact=artifact)
    iql = resolve_models(store, PAPER.spec, "iql", artifact=artifact).iql
    out: dict[str, Any] = {"dataset": models.dataset.id if models.dataset else None}
    for kind, model in (("critic", models.critic), ("aae", models.aae), ("iql", iql)):
        if model is not None:
            out[kind] = {"artifact": model.id, "train_s": model.metrics.get("train_seconds")}
    return out


def _evaluation(
    store: Any, artifact: str, policy: str, episodes: int, transitions: str
) -> dict[str, Any]:
    from hoflon_cli.jobs.control import control
    from hoflon_cli.plants import PAPER

    settings = {"one worker": (1, "local"), "--jobs 2": (2, "local"), "dask, 2": (2, "dask")}
    out: dict[str, Any] = {"episodes_per_change": episodes}
    rewards = {}
    for name, (jobs, backend) in settings.items():
        started = time.perf_counter()
        result = control(
            store, PAPER, policy, episodes=episodes, seed=0, jobs=jobs, backend=backend,
            artifact=artifact, transitions=transitions,
        )  # fmt: skip
        seconds = time.perf_counter() - started
        by = result.metrics["by_transition"]
        rewards[name] = {label: cell.get("mean") for label, cell in by.items()}
        out[name] = {
            "seconds": round(seconds, 2),
            "episodes": int(result.metrics["n_episodes"]),
            "rollout": result.artifact.id,
        }
    base = out["one worker"]["seconds"]
    for name in settings:
        out[name]["speed_up"] = round(base / out[name]["seconds"], 2)
    first = next(iter(rewards.values()))
    out["same_rewards"] = all(r == first for r in rewards.values())
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, required=True, help="the grade study's store")
    parser.add_argument("--artifact", default="grades", help="dataset ref of the study's models")
    parser.add_argument("--episodes", type=int, default=2, help="episodes of each change")
    parser.add_argument("--transitions", default="all")
    parser.add_argument("--policies", default="pi,hoflon")
    parser.add_argument("--runs-per-transition", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from hoflon_cli.store import ArtifactStore

    store = ArtifactStore(args.store)
    report: dict[str, Any] = {
        "generation": _generation(args.runs_per_transition, args.seed),
        "training": _training(store, args.artifact),
        "evaluation": {
            policy: _evaluation(store, args.artifact, policy, args.episodes, args.transitions)
            for policy in args.policies.split(",")
        },
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
