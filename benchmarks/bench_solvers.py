"""Decision-time solvers: latency and objective of the portfolio vs the batched solver (JSON).

For each plant: generate a dataset with ``generate_dataset``, train (or load) a critic and an
AAE, draw recorded states (dataset rows with their a_{k−1}), and solve each state alone with
both solvers (per-step latency, as a controller of one plant would see it). Both chosen actions
are then re-scored in one call so the objective values are comparable; the report gives the
latency percentiles, their ratio, and the fraction of states where the batched objective is at
least the portfolio's minus 1e-9. It also times the batched solver on all states in one
lockstep batch (the amortised cost per episode-step in closed-loop evaluation) and the
critic's prediction cost per row.

The batched solver runs with both critic backends (``[control] critic_backend``: the reduced
trees, "compiled", and XGBoost's own predictions, "xgboost") on every state in the same run:
``batched`` is the config's backend, ``batched_<other>`` the other, and ``backends`` says on how
many states they chose identical actions and how their objectives compare.
``--portfolio-states N`` solves only the first N states with the portfolio (seconds each).
``--profile-top K`` profiles the single-state solves once more (cProfile) and adds the K
functions with the most own time, in ms per state, under ``profile``.

Single-state solves run the critic on ``--threads`` threads (default 1: fastest for one-row
and few-hundred-row calls, above all on a busy machine); the lockstep batch uses all cores.

Usage::

    .venv/bin/python benchmarks/bench_solvers.py --plant poly --models /tmp/models/poly
    .venv/bin/python benchmarks/bench_solvers.py --plant paper --small --n-states 50
    .venv/bin/python benchmarks/bench_solvers.py --plant paper --models DIR --profile exact

``--models DIR`` expects ``DIR/data.parquet``, ``DIR/critic`` and ``DIR/aae`` (as written by
``QCritic.save``/``AdversarialAutoencoder.save``); without it the models are trained here with
the package defaults (``--small``: the learn library's small profile).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np


def _models(plant: str, models: Path | None, small: bool, n_runs: int) -> tuple[Any, Any, Any, str]:
    import pandas as pd

    from hoflon_cli.config import load_config
    from hoflon_cli.data.generate import generate_dataset
    from hoflon_cli.learn.aae import AAEConfig, AdversarialAutoencoder, train_aae
    from hoflon_cli.learn.critic import CriticConfig, train_critic
    from hoflon_cli.learn.critics import load_critic
    from hoflon_cli.plants import get_plant

    definition = get_plant(plant)
    spec = definition.spec
    if models is not None:
        frame = pd.read_parquet(models / "data.parquet")
        critic = load_critic(models / "critic", plant=spec)  # any kind: ensemble, sparse GP
        aae = AdversarialAutoencoder.load(models / "aae", plant=spec)
        return frame, critic, aae, f"loaded from {models}"
    frame = generate_dataset(definition, n_runs, seed=0).frame
    profile = "small" if small else None
    critic, _ = train_critic(
        frame, spec, load_config(CriticConfig, definition, "critic", profile=profile)
    )
    aae, _ = train_aae(frame, spec, load_config(AAEConfig, definition, "aae", profile=profile))
    return frame, critic, aae, "small profile" if small else "package defaults"


def _states(frame: Any, plant: Any, n_states: int, initial: np.ndarray, seed: int) -> dict:
    """Recorded states: row k's observation/errors/integrators, row k−1's integrators/action."""
    spec = plant.spec
    rng = np.random.default_rng(seed)
    index = np.sort(rng.choice(len(frame), size=n_states, replace=False))
    steps = frame["step"].to_numpy()[index]
    prev = np.maximum(index - 1, 0)
    first = steps == 0

    def cols(names: Any, rows: np.ndarray) -> np.ndarray:
        return frame[list(names)].to_numpy(dtype=np.float64)[rows]

    held = np.where(first[:, None], 0.0, cols(spec.integrators, prev))
    # row k's integrators are the unheld ones only where the logged action is inside the box
    observations = cols(spec.observation_names, index)
    errors = cols(spec.errors, index)
    features = plant.loop_features(n_states)
    features.set_integrators(held)
    return {
        "observations": observations,
        "errors": errors,
        "advanced": features.preview(errors),  # I_k with nothing held, as the controller sees it
        "held": held if plant.loops.hold != "never" else None,
        "previous": np.where(first[:, None], initial, cols(spec.action_names, prev)),
    }


def _percentiles(values: list[float]) -> dict[str, float]:
    array = np.asarray(values)
    return {
        "p50_ms": float(np.percentile(array, 50)),
        "p95_ms": float(np.percentile(array, 95)),
        "mean_ms": float(array.mean()),
        "max_ms": float(array.max()),
    }


def _profile(work: Any, n_states: int, top: int) -> dict[str, Any]:
    """cProfile of ``work()``: the ``top`` functions by own time, in ms per state.

    Profiling slows small Python calls more than compiled ones, so the shares are a guide to
    where the time goes; the timings above are measured without it.
    """
    import cProfile
    import pstats

    profiler = cProfile.Profile()
    profiler.enable()
    work()
    profiler.disable()
    stats = pstats.Stats(profiler).stats  # type: ignore[attr-defined]
    total = sum(entry[2] for entry in stats.values())
    rows = sorted(stats.items(), key=lambda item: -item[1][2])[:top]
    return {
        "profiled_ms_per_state": 1e3 * total / n_states,
        "top_own_time": [
            {
                "function": f"{Path(file).name}:{line}({name})",
                "calls_per_state": entry[1] / n_states,
                "own_ms_per_state": 1e3 * entry[2] / n_states,
                "cumulative_ms_per_state": 1e3 * entry[3] / n_states,
            }
            for (file, line, name), entry in rows
        ],
    }


def bench(
    plant: str,
    config: Any,
    frame: Any,
    critic: Any,
    aae: Any,
    n_states: int,
    threads: int = 1,
    save: Path | None = None,
    portfolio_states: int | None = None,
    profile_top: int = 0,
) -> dict:
    """Latency and objective of both solvers on ``n_states`` recorded states.

    The batched solver runs with both critic backends in the same run, each state solved by
    each: ``batched`` uses ``config.critic_backend`` and ``batched_<other>`` the other one; their
    actions and objectives are compared state by state. The portfolio (on the first
    ``portfolio_states`` states, default all) calls XGBoost, as the authors' code does.
    """
    from hoflon_cli.control.decision import DecisionMaker
    from hoflon_cli.control.objective import critic_action_knots
    from hoflon_cli.control.solvers import BatchedSolver, PortfolioSolver
    from hoflon_cli.plants import get_plant

    definition = get_plant(plant)
    spec = definition.spec
    # the controller's own objective (scales, critic knots, exact lines) and warm start
    backend = config.critic_backend
    other = "xgboost" if backend == "compiled" else "compiled"
    decision = DecisionMaker(definition, critic, aae, config)
    started = time.perf_counter()
    reference = DecisionMaker(definition, critic, aae, replace(config, critic_backend=other))
    init_other_s = time.perf_counter() - started
    objectives = {backend: decision.objective, other: reference.objective}
    scales, objective = decision.scales, decision.objective
    knots = critic_action_knots(critic, spec)
    states = _states(frame, definition, n_states, decision.initial, seed=1)
    t = config.transient
    weights = np.tile([t.w_q, t.w_ae, t.w_du], (n_states, 1))
    warp = knots if config.batched.warp == "critic" else None
    batched = BatchedSolver(config.batched, spec.action_low, spec.action_high, warp)
    portfolio = PortfolioSolver(config.portfolio, spec.action_low, spec.action_high)
    n_portfolio = n_states if portfolio_states is None else min(portfolio_states, n_states)

    def problem(rows: Any, name: str = backend) -> Any:
        return objectives[name].problem(
            states["observations"][rows],
            states["errors"][rows],
            states["advanced"][rows],
            states["previous"][rows],
            weights[rows],
            None if states["held"] is None else states["held"][rows],
        )

    booster = getattr(critic, "booster_", None)
    if booster is not None and threads > 0:  # single-state solves: one thread is fastest
        booster.set_param({"nthread": threads})
    for name in objectives:  # compile and warm both paths before timing
        batched.solve(problem([0], name), states["previous"][[0]])
    ms: dict[str, list[float]] = {backend: [], other: []}
    found: dict[str, list[np.ndarray]] = {backend: [], other: []}
    slow_ms, slow_a, slow_evals = [], [], []
    for i in range(n_states):
        rows = [i]
        for name in (backend, other):
            started = time.perf_counter()
            found[name].append(
                batched.solve(problem(rows, name), states["previous"][rows]).actions[0]
            )
            ms[name].append(1e3 * (time.perf_counter() - started))
        if i < n_portfolio:
            started = time.perf_counter()
            result = portfolio.solve(problem(rows, "xgboost"), states["previous"][rows])
            slow_ms.append(1e3 * (time.perf_counter() - started))
            slow_a.append(result.actions[0])
            slow_evals.append(int(result.n_evaluations[0]))
    fast_ms, fast_a, other_a = ms[backend], found[backend], found[other]
    profile = None
    if profile_top:  # where one decision's time goes: cProfile over the same solves again
        profile = _profile(
            lambda: [batched.solve(problem([i]), states["previous"][[i]]) for i in range(n_states)],
            n_states,
            profile_top,
        )
    every = np.arange(n_states)
    rescored = problem(every).evaluate(np.stack([fast_a, other_a], axis=1)).total
    fast_j, other_j = rescored[:, 0], rescored[:, 1]
    some = np.arange(n_portfolio)
    slow_j = fast_j[:0]
    if n_portfolio:
        slow_j = problem(some).evaluate(np.asarray(slow_a)[:, None, :]).total[:, 0]
    if save is not None:  # per-state results, for studying where the solvers differ
        np.savez(
            save,
            portfolio_actions=np.asarray(slow_a),
            fast_actions=np.asarray(fast_a),
            other_backend_actions=np.asarray(other_a),
            portfolio_objective=slow_j,
            fast_objective=fast_j,
            other_backend_objective=other_j,
            portfolio_ms=np.asarray(slow_ms),
            fast_ms=np.asarray(fast_ms),
            other_backend_ms=np.asarray(ms[other]),
        )

    if booster is not None:
        booster.set_param({"nthread": 0})  # lockstep batches: all cores
    lockstep_ms = {}
    for name in (backend, other):
        lockstep = problem(every, name)
        started = time.perf_counter()
        batched.solve(lockstep, states["previous"])
        lockstep_ms[name] = 1e3 * (time.perf_counter() - started) / n_states
        if name == backend:
            counts = lockstep

    X = objective.critic_layout.with_actions(
        objective.critic_layout.base(states["observations"], states["errors"], states["advanced"]),
        np.broadcast_to(states["previous"][:, None, :], (n_states, 50, spec.n_actions)).copy(),
    )
    critic.predict(X[:10])
    started = time.perf_counter()
    critic.predict(X)
    per_row_us = 1e6 * (time.perf_counter() - started) / len(X)
    started = time.perf_counter()
    for _ in range(20):
        critic.predict(X[:1])
    single_row_ms = 1e3 * (time.perf_counter() - started) / 20

    fast_stats, other_stats = _percentiles(fast_ms), _percentiles(ms[other])
    fast_a, other_a = np.asarray(fast_a), np.asarray(other_a)
    result = {
        "plant": plant,
        "n_states": n_states,
        "critic_threads_single_state": threads,
        "load_average": list(__import__("os").getloadavg()),
        "phi_space": config.phi_space,
        "normalize": config.normalize,
        "weights": {"w_q": t.w_q, "w_ae": t.w_ae, "w_du": t.w_du},
        "scales": scales.to_dict(),
        "batched": {
            **fast_stats,
            "critic_backend": backend,
            "rows_per_step": batched.rows_per_step,
            "critic_rows_per_step": counts.n_critic_rows / n_states,
            "model_calls_per_step": counts.n_calls,
            "critic_calls_per_step": counts.n_critic_calls,
            "line_rounds": config.batched.line_rounds,
            "line_from_previous": config.batched.line_from_previous,
            "lockstep_ms_per_state": lockstep_ms[backend],
            "mean_objective": float(fast_j.mean()),
        },
        f"batched_{other}": {
            **other_stats,
            "critic_backend": other,
            "lockstep_ms_per_state": lockstep_ms[other],
            "decision_maker_init_s": init_other_s,
            "mean_objective": float(other_j.mean()),
        },
        "backends": {
            "p50_speedup": other_stats["p50_ms"] / fast_stats["p50_ms"],
            "fraction_identical_actions": float(np.mean(np.all(fast_a == other_a, axis=1))),
            "fraction_identical_objective": float(np.mean(fast_j == other_j)),
            f"fraction_{backend}_objective_ge_{other}": float(np.mean(fast_j >= other_j)),
            "worst_objective_gap": float(np.min(fast_j - other_j)),
        },
        "critic_us_per_row": per_row_us,
        "critic_single_row_ms": single_row_ms,
    }
    if profile is not None:
        result["profile"] = profile
    if n_portfolio:
        slow_stats = _percentiles(slow_ms)
        ours = fast_j[:n_portfolio]
        ratio = np.asarray(slow_ms) / np.asarray(fast_ms[:n_portfolio])
        result["portfolio"] = {
            **slow_stats,
            "n_states": n_portfolio,
            "critic_backend": "xgboost",
            "methods": list(config.portfolio.methods),
            "mean_evaluations": float(np.mean(slow_evals)),
            "mean_objective": float(slow_j.mean()),
        }
        result |= {
            "latency_ratio_p50": slow_stats["p50_ms"]
            / _percentiles(fast_ms[:n_portfolio])["p50_ms"],
            "latency_ratio_mean": float(np.mean(slow_ms) / np.mean(fast_ms[:n_portfolio])),
            "latency_ratio_median_per_state": float(np.median(ratio)),
            "fraction_fast_ge_portfolio": float(np.mean(ours >= slow_j - 1e-9)),
            "mean_objective_gap": float(np.mean(ours - slow_j)),
            "worst_objective_gap": float(np.min(ours - slow_j)),
            "fraction_fast_ge_portfolio_rel1e-6": float(
                np.mean(ours >= slow_j - 1e-6 * np.maximum(np.abs(slow_j), 1.0))
            ),
            "fraction_fast_ge_portfolio_rel1e-4": float(
                np.mean(ours >= slow_j - 1e-4 * np.maximum(np.abs(slow_j), 1.0))
            ),
        }
    return result


def main() -> None:
    from hoflon_cli.config import load_config
    from hoflon_cli.control.config import ControlConfig

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plant", choices=["poly", "paper"], action="append")
    parser.add_argument("--models", type=Path, help="directory with data.parquet, critic/, aae/")
    parser.add_argument("--small", action="store_true", help="train with the small profile")
    parser.add_argument("--n-states", type=int, default=200)
    parser.add_argument("--n-runs", type=int, default=100, help="dataset size when training")
    parser.add_argument(
        "--config", type=Path, help="TOML with a [control] table (default: package defaults)"
    )
    parser.add_argument(
        "--profile", help="a [profiles.NAME] of the plant's config for [control] (e.g. exact)"
    )
    parser.add_argument("--authors", action="store_true", help="also run the authors' weights")
    parser.add_argument(
        "--threads", type=int, default=1, help="critic threads for single-state solves (0: all)"
    )
    parser.add_argument(
        "--save", type=Path, help="write the per-state actions, objectives and times (.npz)"
    )
    parser.add_argument(
        "--portfolio-states",
        type=int,
        help="solve only the first N states with the portfolio (0: none; default all)",
    )
    parser.add_argument(
        "--profile-top",
        type=int,
        default=0,
        metavar="K",
        help="also profile the single-state solves: the K functions with the most own time",
    )
    parser.add_argument(
        "--critic-backend",
        choices=["compiled", "xgboost"],
        help="the backend of the 'batched' figures (default the config's; the other is run too)",
    )
    args = parser.parse_args()
    out = []
    for plant in args.plant or ["poly", "paper"]:
        models = args.models if args.models is None or len(args.plant or []) == 1 else None
        frame, critic, aae, source = _models(plant, models, args.small, args.n_runs)
        from hoflon_cli.config import package_defaults
        from hoflon_cli.plants import get_plant

        if "control" in package_defaults(plant) or args.config is not None:
            config = load_config(
                ControlConfig, get_plant(plant), "control", path=args.config, profile=args.profile
            )
            settings = [(args.profile or "config", config)]
            if args.authors:
                settings.append(("authors", authors_config(plant, config)))
        else:  # no [control] table in the package defaults yet: the authors' settings
            settings = [("authors", authors_config(plant))]
        for label, cfg in settings:
            save = None
            if args.save is not None:
                save = args.save.with_name(f"{args.save.stem}_{plant}_{label}.npz")
            if args.critic_backend is not None:
                cfg = replace(cfg, critic_backend=args.critic_backend)
            result = bench(
                plant,
                cfg,
                frame,
                critic,
                aae,
                args.n_states,
                args.threads,
                save,
                args.portfolio_states,
                args.profile_top,
            )
            result["models"] = source
            result["setting"] = label
            out.append(result)
    print(json.dumps(out, indent=2))


_CORRIDOR_PAPER = (3.0 / 64.0, 0.4 / 7.0, 0.8 / 9.0)
_AUTHORS: dict[str, dict[str, Any]] = {
    # docs/method.md §6: the authors' code (weights, φ_lat space, schedule, portfolio)
    "poly": {
        "w_q": 6.0,
        "w_ae": 0.5,
        "w_du": 0.025,
        "phi_space": "raw",
        "normalize": False,
        "corridor": (0.04, 0.04),
        "corridor_steps": 4,
        "initial_action": (0.7, 0.5),
    },
    "paper": {
        "w_q": 0.5313,
        "w_ae": 0.05225,
        "w_du": 11.04,
        "settled_w_du": 15.04,
        "corridor": _CORRIDOR_PAPER,
        "corridor_steps": 1,
        "corridor_inclusive": True,
        "latch": False,
        "settle_after_step": 235,
        "phi_space": "scaled",
        "normalize": False,
        "initial_action": (0.0, 0.0, 0.0, 0.5),
    },
}
_AUTHORS_PORTFOLIO: dict[str, dict[str, Any]] = {
    "poly": {},
    "paper": {
        "methods": ("nelder-mead", "powell"),
        "maxiter": 800,
        "powell_bounded": False,
        "clip_during_search": True,
    },
}


def authors_config(plant: str, base: Any = None) -> Any:
    """The authors' [control] settings of ``plant`` (docs/method.md §6) on top of ``base``."""
    from hoflon_cli.control.config import ControlConfig

    base = base if base is not None else ControlConfig()
    portfolio = replace(base.portfolio, **_AUTHORS_PORTFOLIO[plant])
    return replace(base, portfolio=portfolio, **_AUTHORS[plant])


if __name__ == "__main__":
    main()
