"""Benchmark: the single critic against an uncertain one scored μ − κσ, in closed loop (JSON).

On a store with a plant's dataset, AAE and two critics trained on the same dataset — the single
XGBoost critic and one with a spread (a bootstrap ensemble, ``[critic] members = M``, or the
sparse GP, ``[critic] model = "sparse-gp"``) — runs HOFLON with the shipped ``[control]``
settings (or ``--config``) for ``--episodes`` episodes of the **validation** streams (the ones
that choose settings; ``--purpose evaluation`` for the final table): the single critic (the
baseline, in the same run), then the uncertain one at every ``--kappa``. For each: mean,
median, lowest and highest episode reward; the mean reward of the start-up (steps 0–9), the
approach (10–49) and the steady state (50 on); the peak of every observation the plant caps
(poly: the reactor temperature) and the episodes crossing a safety limit; the median solve
time per step and the wall time; the critic's error on the states the controller visited (its
logged Q̂ against the discounted return the episode then collected, RMSE and bias per range of
steps) beside its own hold-out R² and RMSE on logged runs, 95 % interval coverage and mean
spread (from its artifact's metrics). Without ``--store`` the models are made here first, in a
temporary store (8 runs, the ``small`` profile, a 3-member ensemble; 2 episodes of 20 steps):
``make bench`` runs it that way, for the loop's cost.

Usage::

    .venv/bin/hoflon --store S train-critic --plant poly --config ens5.toml   # [critic] members = 5
    .venv/bin/python benchmarks/bench_critic_uncertainty.py --store S --plant poly \\
        --single v1 --uncertain v2 --kappa 0 1 3 --episodes 20 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["main", "run"]


def _reward_stats(rollout: Any) -> dict[str, Any]:
    episodes = rollout.episodes
    ok = episodes[episodes["status"] == "ok"]
    reward = ok["cumulative_reward"].to_numpy(np.float64)
    lowest = int(ok["run_id"].to_numpy()[int(np.argmin(reward))]) if len(reward) else None
    return {
        "episodes": len(episodes),
        "failed": int((episodes["status"] != "ok").sum()),
        "mean": float(reward.mean()) if len(reward) else None,
        "median": float(np.median(reward)) if len(reward) else None,
        "lowest": float(reward.min()) if len(reward) else None,
        "lowest_run_id": lowest,
        "highest": float(reward.max()) if len(reward) else None,
    }


PHASES = ((0, 10), (10, 50), (50, None))
"""Step ranges the reward is summed over (the start-up, the approach, the steady state)."""


def _finished_by_phase(rollout: Any) -> tuple[Any, list[tuple[str, np.ndarray]]]:
    """The finished episodes' steps, and per range of steps its name and row mask (the ranges
    the episodes reach)."""
    frame = rollout.frame
    ok = rollout.episodes.loc[rollout.episodes["status"] == "ok", "run_id"]
    frame = frame[frame["run_id"].isin(ok)]
    step = frame["step"].to_numpy()
    phases = []
    for start, stop in PHASES:
        inside = (step >= start) & (step < (np.inf if stop is None else stop))
        name = f"steps {start}-{'end' if stop is None else stop - 1}"
        phases.append((name, inside))
    return frame, phases


def _phases(rollout: Any) -> dict[str, float | None]:
    """Mean over the finished episodes of the reward summed over each range of steps (None
    where the episodes are too short to reach it)."""
    frame, phases = _finished_by_phase(rollout)
    out = {}
    for name, inside in phases:
        per_run = frame[inside].groupby("run_id")["reward"].sum()
        out[name] = float(per_run.mean()) if len(per_run) else None
    return out


def _critic_error(rollout: Any, gamma: float) -> dict[str, Any]:
    """The critic's error on the states the controller visited, per range of steps.

    Q̂ as logged at each step (the critic's value of the chosen action) against the discounted
    return the episode then actually collected from that step (the critic's own target,
    truncated at the episode's end): RMSE and bias (mean of Q̂ − G; > 0: optimistic). With
    κ > 0 the logged Q̂ is the controller's critic term μ − κσ, so its bias includes −κσ.
    """
    from hoflon_cli.learn.returns import discounted_returns

    frame, phases = _finished_by_phase(rollout)
    returns = discounted_returns(frame["reward"].to_numpy(), frame["run_id"].to_numpy(), gamma)
    error = frame["q_hat"].to_numpy(np.float64) - returns
    out: dict[str, Any] = {}
    for name, inside in phases:
        out[name] = (
            {
                "rmse": float(np.sqrt(np.mean(error[inside] ** 2))),
                "bias": float(np.mean(error[inside])),
            }
            if inside.any()
            else None  # episodes shorter than the range
        )
    return out


def _peaks(plant: Any, rollout: Any) -> dict[str, Any]:
    """Highest (lowest) value of every observation with a safety ceiling (floor), physical
    units, and the episodes that crossed a limit."""
    frame, spec = rollout.frame, plant.spec
    limits = getattr(plant.make_simulator(), "safety", None)
    out: dict[str, Any] = {}
    if limits is None:
        return out
    for name, pick in [(n, np.max) for n in limits.ceilings] + [(n, np.min) for n in limits.floors]:
        j = spec.observation_names.index(name)
        out[name] = float(pick(spec.observations[j].to_physical(frame[name].to_numpy(np.float64))))
    if "violations" in rollout.episodes.columns:
        out["episodes_crossing"] = int((rollout.episodes["violations"] > 0).sum())
    return out


def _small_store(plant: Any, args: argparse.Namespace) -> Any:
    """A temporary store: 8 runs, the ``small`` profile's single critic (v1), a 3-member
    ensemble of it (v2) and AAE; ``args`` then names them and runs short episodes."""
    import atexit
    import shutil
    import tempfile

    from hoflon_cli.jobs.data import generate
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.jobs.train import train

    root = Path(tempfile.mkdtemp(prefix="hoflon-bench-"))
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    store = open_store(root / "store")
    generate(store, plant, runs=8, seed=0)
    members = root / "members.toml"
    members.write_text("[critic]\nmembers = 3\n", encoding="utf-8")
    train(store, plant, "critic", profile="small", seed=0)
    train(store, plant, "critic", profile="small", seed=0, config_path=members)
    train(store, plant, "aae", profile="small", seed=0)
    args.single, args.uncertain = "v1", "v2"
    args.steps = args.steps or 20
    return store


def run(args: argparse.Namespace) -> dict[str, Any]:
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.evaluate.closed_loop import evaluate
    from hoflon_cli.jobs.models import load_critic_and_aae, resolve_models
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.plants.registry import get_plant

    plant = get_plant(args.plant)
    if args.store is None:  # a throw-away store with small models: the loop's cost, not its result
        store = _small_store(plant, args)
    else:
        store = open_store(Path(args.store))
    base = load_config(ControlConfig, plant, "control", path=args.config)
    cases: list[tuple[str, str, float]] = [("single", args.single, 0.0)]
    cases += [(f"uncertain kappa={k:g}", args.uncertain, k) for k in args.kappa]
    loaded: dict[str, tuple[Any, Any, Any]] = {}
    results = []
    for label, critic_ref, kappa in cases:
        if critic_ref not in loaded:
            models = resolve_models(store, plant.spec, "hoflon", critic=critic_ref, aae=args.aae)
            critic, aae = load_critic_and_aae(plant, models, manifold_pass=base.manifold_pass)
            loaded[critic_ref] = (models, critic, aae)
        models, critic, aae = loaded[critic_ref]
        settings = replace(base, kappa=kappa)
        print(f"{plant.spec.short}: {label} …", file=sys.stderr, flush=True)
        started = time.perf_counter()
        rollout = evaluate(
            plant,
            HoflonController(plant, critic, aae, settings),
            args.episodes,
            args.seed,
            jobs=args.jobs,
            purpose=args.purpose,
            safety=True,
            n_steps=args.steps,
        )
        wall = time.perf_counter() - started
        entry = {
            "case": label,
            "critic": models.critic.id,
            "kappa": kappa,
            "reward": _reward_stats(rollout),
            "reward_by_phase": _phases(rollout),
            "critic_error_visited": _critic_error(rollout, critic.config.gamma),
            "peaks": _peaks(plant, rollout),
            "solve_ms_median": float(np.median(rollout.frame["solve_ms"].to_numpy())),
            "wall_seconds": wall,
        }
        metrics = models.critic.metrics
        entry["critic_model"] = metrics.get("model") or (
            f"ensemble of {metrics['members']}" if metrics.get("members", 1) > 1 else "xgboost"
        )
        entry["critic_metrics"] = {
            k: metrics.get(k)
            for k in (
                "members",
                "r2_holdout_runs",
                "rmse_holdout_runs",
                "r2_holdout_runs_member0",
                "coverage95_holdout_runs",
                "coverage95_latent_holdout_runs",
                "sigma_holdout_mean",
                "sigma_train_mean",
            )
            if k in metrics
        }
        print(f"  {json.dumps(entry['reward'])}", file=sys.stderr, flush=True)
        results.append(entry)
    baseline = results[0]
    for entry in results:
        entry["wall_ratio_to_single"] = entry["wall_seconds"] / baseline["wall_seconds"]
        if entry["reward"]["mean"] is not None and baseline["reward"]["mean"] is not None:
            entry["mean_minus_single"] = entry["reward"]["mean"] - baseline["reward"]["mean"]
    return {
        "benchmark": "critic_uncertainty",
        "plant": plant.spec.id,
        "purpose": args.purpose,
        "episodes": args.episodes,
        "seed": args.seed,
        "jobs": args.jobs,
        "config": str(args.config) if args.config else None,
        "results": results,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--store",
        default=None,
        help="store with the dataset, AAE and critics (default: small models made here)",
    )
    parser.add_argument("--plant", default="poly")
    parser.add_argument("--single", default="v1", help="the single critic (vN, tag or id)")
    parser.add_argument(
        "--uncertain",
        "--ensemble",
        default="v2",
        help="the critic with a spread: an ensemble or a sparse GP (vN, tag or id)",
    )
    parser.add_argument("--aae", default=None, help="the AAE (default: newest on the dataset)")
    parser.add_argument("--kappa", type=float, nargs="+", default=[0.0, 1.0, 3.0])
    parser.add_argument("--episodes", type=int, default=None, help="default 20 (2 without --store)")
    parser.add_argument(
        "--steps", type=int, default=None, help="episode length (default: the plant's)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--purpose", choices=["validation", "evaluation"], default="validation")
    parser.add_argument("--config", type=Path, default=None, help="a TOML with [control] tables")
    args = parser.parse_args(argv)
    if args.episodes is None:
        args.episodes = 20 if args.store else 2
    print(json.dumps(run(args), indent=2, allow_nan=False))


if __name__ == "__main__":
    main()
