"""``hoflon control``: frozen artifacts in, closed-loop evaluation episodes out (a rollout).

The command never trains. It resolves which critic + AAE (HOFLON) or IQL model to use, checks
that they belong to this plant and to one dataset, runs the episodes through the shared
closed-loop runner, and writes a rollout artifact (every step, per-episode metrics, solve times
and, for HOFLON, the objective's terms at the chosen action).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli.common import (
    console,
    emit,
    err_console,
    open_store,
    plant_spec,
    tag_new_artifact,
)
from hoflon_cli.cli.common import progress as progress_bar
from hoflon_cli.errors import ArtifactError, HoflonError, StoreError

__all__ = ["control", "resolve_models", "ModelChoice"]

STRATEGIES = ("hoflon", "iql", "pi", "oracle")


@dataclass(frozen=True)
class ModelChoice:
    """Which artifacts a rollout uses (all verified, all of one plant and one dataset)."""

    dataset: Any
    critic: Any = None
    aae: Any = None
    iql: Any = None

    def ids(self) -> dict[str, str]:
        """Artifact ids by role, for the manifest."""
        named = {"dataset": self.dataset, "critic": self.critic, "aae": self.aae, "iql": self.iql}
        return {role: art.id for role, art in named.items() if art is not None}


def _dataset_of(artifact: Any) -> str | None:
    parents = [p for p in artifact.parents if "/dataset/" in p]
    return parents[0] if parents else None


def _newest_on(store: Any, kind: str, plant_id: str, dataset_id: str) -> Any:
    candidates = [a for a in store.list(kind=kind, plant=plant_id) if _dataset_of(a) == dataset_id]
    if not candidates:
        # listings skip artifacts whose manifest cannot be read; name such a one rather than
        # telling the user to train a model that is there but unreadable
        broken = [
            r for r in store.verify(kind=kind, plant=plant_id) if not r.ok and ":" not in r.id
        ]
        if broken:
            raise ArtifactError(broken[-1].problem or f"{broken[-1].id} cannot be read")
        return None
    return store.resolve(f"v{max(a.version for a in candidates)}", kind=kind, plant=plant_id)


def _command(kind: str, spec: Any, dataset_id: str | None) -> str:
    dataset = f" --dataset {dataset_id}" if dataset_id else ""
    return f"hoflon train-{kind} --plant {spec.short}{dataset}"


def resolve_models(
    store: Any,
    spec: Any,
    strategy: str,
    *,
    artifact: str = "latest",
    critic: str | None = None,
    aae: str | None = None,
    iql: str | None = None,
) -> ModelChoice:
    """Pick the artifacts of a strategy.

    ``artifact="latest"`` takes the newest model(s) of the strategy and, for HOFLON, the newest
    AAE trained on the same dataset as the newest critic. Any other ``artifact`` names a dataset
    (vN, tag or id): the newest models trained on it. ``critic``/``aae``/``iql`` pick explicit
    versions; all chosen models must share one dataset.

    Raises:
        StoreError: naming the command to run when something is missing or mismatched.
    """
    short = spec.short
    if store.latest("dataset", spec.id, verify=False) is None:
        raise StoreError(
            f"no dataset for {spec.id} yet; run: hoflon generate-data --plant {short} --runs 100"
        )
    dataset_id: str | None = None
    if artifact != "latest":
        dataset_id = store.resolve(artifact, kind="dataset", plant=spec.id).id
    explicit = {"critic": critic, "aae": aae, "iql": iql}
    needed = {"hoflon": ("critic", "aae"), "iql": ("iql",), "pi": (), "oracle": ()}[strategy]
    chosen: dict[str, Any] = {}
    for kind in needed:
        ref = explicit[kind]
        if ref is not None:
            chosen[kind] = store.resolve(ref, kind=kind, plant=spec.id)
    for kind in needed:
        if kind in chosen:
            continue
        anchor = dataset_id or next((_dataset_of(a) for a in chosen.values()), None)
        if anchor is None:
            newest = store.latest(kind, spec.id)
            if newest is None:
                raise StoreError(
                    f"no {kind} artifact for {spec.id} yet; run: {_command(kind, spec, None)}"
                )
            chosen[kind] = newest
            dataset_id = _dataset_of(newest)
        else:
            found = _newest_on(store, kind, spec.id, anchor)
            if found is None:
                raise StoreError(
                    f"no {kind} artifact trained on {anchor}; run: {_command(kind, spec, anchor)}"
                )
            chosen[kind] = found
            dataset_id = anchor
    origins = {kind: _dataset_of(art) for kind, art in chosen.items()}
    if len(set(origins.values())) > 1:
        detail = ", ".join(f"{chosen[k].id} on {d}" for k, d in origins.items())
        raise StoreError(f"the chosen models were trained on different datasets ({detail})")
    if origins:
        dataset_id = next(iter(origins.values()))
    if dataset_id is None:
        dataset = store.latest("dataset", spec.id)
    else:
        try:
            dataset = store.resolve(dataset_id, kind="dataset", plant=spec.id)
        except ArtifactError:  # it is there but corrupt or tampered with: say so
            raise
        except StoreError:
            raise StoreError(
                f"the dataset {dataset_id} the models were trained on is no longer in the store"
            ) from None
    return ModelChoice(dataset=dataset, **chosen)


def _build_policy(spec: Any, strategy: str, models: ModelChoice, config: Any) -> Any:
    if strategy == "oracle":
        from hoflon_cli.control.oracle import OracleController

        return OracleController(spec, config)
    if strategy == "pi":
        from hoflon_cli.policies.pi import PIPolicy

        return PIPolicy.for_plant(spec, randomize=True)
    if strategy == "iql":
        from hoflon_cli.control.iql_policy import IQLController
        from hoflon_cli.learn.iql import IQLPolicyModel

        model = IQLPolicyModel.load(models.iql.path, plant=spec.id, features=spec.state_features)
        return IQLController(spec, model)
    from hoflon_cli.control.controller import HoflonController
    from hoflon_cli.learn.aae import AdversarialAutoencoder
    from hoflon_cli.learn.critic import QCritic

    critic = QCritic.load(models.critic.path, plant=spec.id, features=spec.critic_features)
    aae = AdversarialAutoencoder.load(models.aae.path, plant=spec.id)
    allowed = (tuple(spec.aae_features), tuple(spec.aae_features_with_integrators))
    if tuple(aae.features) not in allowed:
        raise ArtifactError(
            f"{models.aae.id} has features {list(aae.features)} unknown to {spec.id}"
        )
    return HoflonController(spec, critic, aae, config)


def _oracle_solver(strategy: str, spec: Any) -> str | None:
    if strategy != "oracle":
        return None
    from hoflon_cli.control.oracle import solver_name

    return solver_name(spec)


def control(
    ctx: typer.Context,
    plant: str = typer.Option(..., "--plant", "-p", help="Plant: poly or paper (or the long ids)."),
    artifact: str = typer.Option(
        "latest",
        "--artifact",
        "-a",
        help="latest: the newest models (critic + AAE of one dataset); or a dataset ref (vN, tag, id): the newest models trained on it.",
    ),
    policy: str = typer.Option(
        "hoflon",
        "--policy",
        help="Strategy: hoflon, iql, pi (historical PI) or oracle (true model and state: the ceiling).",
    ),
    episodes: int = typer.Option(100, "--episodes", "-n", help="Number of evaluation episodes."),
    seed: int = typer.Option(
        0, "--seed", help="Evaluation root seed (streams disjoint from any dataset's)."
    ),
    jobs: int = typer.Option(
        1, "--jobs", "-j", help="Parallel workers (results do not depend on it)."
    ),
    backend: str = typer.Option(
        "local", "--backend", help="Where chunks run: local (joblib) or dask (same results)."
    ),
    scheduler: str = typer.Option(
        None,
        "--scheduler",
        help="Dask scheduler address (with --backend dask; default: a local cluster).",
    ),
    solver: str = typer.Option(
        None, "--solver", help="HOFLON solver: batched (fast, default) or portfolio (the authors')."
    ),
    config: Path = typer.Option(
        None, "--config", "-c", help="TOML file whose [control] table overrides the defaults."
    ),
    profile: str = typer.Option(None, "--profile", help="Named settings overlay (e.g. small)."),
    critic: str = typer.Option(None, "--critic", help="Explicit critic artifact (vN, tag or id)."),
    aae: str = typer.Option(None, "--aae", help="Explicit AAE artifact (vN, tag or id)."),
    iql: str = typer.Option(None, "--iql", help="Explicit IQL artifact (vN, tag or id)."),
    steps: int = typer.Option(
        None, "--steps", help="Episode length [default: the plant's horizon]."
    ),
    tag: str = typer.Option(None, "--tag", help="Also tag the rollout artifact with this name."),
) -> None:
    """Run closed-loop evaluation episodes of HOFLON, IQL or the historical PI with frozen artifacts.

    Example: hoflon control --plant poly --artifact latest --policy hoflon --episodes 100
    """
    import dataclasses

    from hoflon_cli.config import config_to_dict, load_config
    from hoflon_cli.control.closed_loop import evaluate
    from hoflon_cli.control.config import ControlConfig
    from hoflon_cli.evaluate.metrics import metric_columns

    spec = plant_spec(plant)
    if policy not in STRATEGIES:
        raise HoflonError(f"unknown --policy {policy!r} (choose hoflon, iql, pi or oracle)")
    for name, value in (("--episodes", episodes), ("--jobs", jobs)):
        if value < 1:
            raise HoflonError(f"{name} must be at least 1, got {value}")
    if steps is not None and steps < 1:
        raise HoflonError(f"--steps must be at least 1, got {steps}")
    from hoflon_cli.parallel import check_backend

    check_backend(backend, scheduler)
    if tag is not None:
        from hoflon_cli.store import check_tag_name

        check_tag_name(tag)
    if policy == "oracle":  # its own [oracle] table; it has no learned models and no --solver
        from hoflon_cli.control.oracle import OracleConfig

        control_config = load_config(
            OracleConfig, spec.short, "oracle", path=config, profile=profile
        )
    else:
        control_config = load_config(
            ControlConfig, spec.short, "control", path=config, profile=profile
        )
    if solver is not None and policy != "oracle":
        control_config = dataclasses.replace(control_config, solver=solver)
    store = open_store(ctx)
    if tag is not None:
        store.tags("rollout", spec.id)  # a corrupt tags file fails now, not after the commit
    models = resolve_models(store, spec, policy, artifact=artifact, critic=critic, aae=aae, iql=iql)
    agent = _build_policy(spec, policy, models, control_config)
    store.check_writable("rollout", spec.id)  # before the episodes, not after them
    with progress_bar(f"{spec.short}: {policy} episodes", total=episodes) as advance:
        rollout = evaluate(
            spec,
            agent,
            episodes,
            seed,
            jobs=jobs,
            n_steps=steps,
            progress=advance,
            backend=backend,
            scheduler=scheduler,
        )
    summary = rollout.summary()
    historical = models.dataset.metrics
    metrics: dict[str, Any] = {
        "n_episodes": episodes,
        "n_not_ok": summary["n_not_ok"],
        **{k: v.to_dict() for k, v in summary.get("metrics", {}).items()},
        "best": summary.get("best"),
    }
    if "solve_ms" in rollout.frame.columns:
        import numpy as np

        solve = rollout.frame["solve_ms"].to_numpy()
        metrics["solve_ms"] = {
            "mean": float(np.mean(solve)),
            "median": float(np.median(solve)),
            "p95": float(np.percentile(solve, 95)),
            "max": float(np.max(solve)),
        }
    run_config = {
        "strategy": policy,
        "plant": spec.id,
        "n_episodes": episodes,
        "n_steps": steps or spec.n_steps,
        "seed": seed,
        "jobs": jobs,
        "solver": control_config.solver if policy == "hoflon" else _oracle_solver(policy, spec),
        "control": config_to_dict(control_config) if policy in ("hoflon", "oracle") else None,
    }
    parents = [art.id for art in (models.critic, models.aae, models.iql, models.dataset) if art]
    with store.create(
        kind="rollout", plant=spec.id, config=run_config, seed=seed, parents=parents
    ) as writer:
        rollout.frame.to_parquet(writer.path / "steps.parquet", index=False)
        rollout.episodes.to_parquet(writer.path / "episodes.parquet", index=False)
        writer.metrics.update(metrics)
        writer.extra.update(
            {
                "strategy": policy,
                "artifacts": models.ids(),
                "evaluation_seed": seed,
                "evaluation": rollout.metadata,
                "solver": run_config["solver"],
                "dataset_summary": {
                    "cumulative_reward": historical.get("cumulative_reward"),
                    "best": historical.get("best"),
                },
            }
        )
    art = writer.artifact
    if tag is not None:
        tag_new_artifact(store, art.id, tag)
    result = {
        "artifact": art.id,
        "path": str(art.path),
        "artifacts": models.ids(),
        "metrics": metrics,
    }

    def render() -> None:
        from rich.table import Table

        from hoflon_cli.evaluate.metrics import metric_label

        table = Table(
            title=f"{spec.id}: {policy}, {episodes} episodes (seed {seed}) vs the historical dataset",
            title_justify="left",
        )
        for column in ("metric", "mean ± std", "min", "max", "historical mean", "historical best"):
            table.add_column(column, justify="left" if column == "metric" else "right")
        best = historical.get("best") or {}
        for column in metric_columns(spec):
            m = metrics.get(column)
            h = historical.get(column) or {}
            if m is None:
                continue
            fmt = "{:.1f}" if column == "cumulative_reward" else "{:.4f}"
            table.add_row(
                metric_label(spec, column),
                f"{fmt.format(m['mean'])} ± {fmt.format(m['std'])}",
                fmt.format(m["min"]),
                fmt.format(m["max"]),
                fmt.format(h["mean"]) if "mean" in h else "—",
                fmt.format(best[column]) if column in best else "—",
            )
        console.print(table)
        if "solve_ms" in metrics:
            s = metrics["solve_ms"]
            console.print(
                f"solve time per step: mean {s['mean']:.2f} ms, median {s['median']:.2f} ms, max {s['max']:.2f} ms"
            )
        if metrics["n_not_ok"]:
            err_console.print(
                f"[yellow]{metrics['n_not_ok']} episode(s) did not finish cleanly; see episodes.parquet[/]"
            )
        console.print(f"rollout {art.id} ({', '.join(models.ids().values())})")
        err_console.print(f"stored in {art.path}")

    emit(ctx, result, render)
