"""``hoflon control``: frozen artifacts in, closed-loop evaluation episodes out (a rollout)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import console, emit, err_console, open_store, progress, resolve_plant

__all__ = ["control"]

POLICY = typer.Option(
    "hoflon",
    "--policy",
    help="Strategy: hoflon, iql, pi (historical PI), oracle (true model and state, keeping the plant's safety limits: the ceiling) or oracle-unconstrained (the same, ignoring them).",
)
EPISODES = typer.Option(100, "--episodes", "-n", help="Number of evaluation episodes.")
EVAL_SEED = typer.Option(
    0, "--seed", help="Evaluation root seed (streams disjoint from any dataset's)."
)
TRANSITIONS = typer.Option(
    None,
    "--transitions",
    metavar="all|LIST",
    help="Every grade change (all) or a list such as A-D,C-F: --episodes episodes of each, "
    "in one rollout.",
)
VALIDATION = typer.Option(
    False,
    "--validation",
    help="Draw the episodes from the validation streams (to choose settings or models; the "
    "evaluation streams are for the final table).",
)
STEPS = typer.Option(None, "--steps", help="Episode length \\[default: the plant's horizon].")


def control(
    ctx: typer.Context,
    plant: str = options.PLANT,
    artifact: str = options.ARTIFACT,
    policy: str = POLICY,
    episodes: int = EPISODES,
    seed: int = EVAL_SEED,
    jobs: int = options.JOBS,
    backend: str = options.BACKEND,
    scheduler: str = options.SCHEDULER,
    solver: str = options.SOLVER,
    config: Path = options.CONFIG,
    profile: str = options.PROFILE,
    critic: str = options.CRITIC,
    aae: str = options.AAE,
    iql: str = options.IQL,
    steps: int = STEPS,
    tag: str = options.TAG,
    transition: str = options.TRANSITION,
    transitions: str = TRANSITIONS,
    validation: bool = VALIDATION,
) -> None:
    """Run closed-loop evaluation episodes of HOFLON, IQL or the historical PI with frozen artifacts.

    Example: hoflon control --plant poly --artifact latest --policy hoflon --episodes 100; on
    another grade change: --plant paper --transition C-F; on every one: --transitions all
    """
    from hoflon_cli.jobs.control import control as run

    definition = resolve_plant(ctx, plant)
    result = run(
        open_store(ctx), definition, policy, episodes=episodes, seed=seed, jobs=jobs,
        backend=backend, scheduler=scheduler, artifact=artifact, critic=critic, aae=aae,
        iql=iql, solver=solver, config_path=config, profile=profile, steps=steps, tag=tag,
        progress=progress, transition=transition, transitions=transitions,
        validation=validation,
    )  # fmt: skip
    art = result.artifact
    data = {"artifact": art.id, "path": str(art.path), "artifacts": result.models.ids()}
    emit(ctx, {**data, "metrics": result.metrics}, lambda: _render(definition.spec, result))


def _render(spec: Any, result: Any) -> None:
    if "transitions" in result.artifact.config:
        return _render_changes(spec, result)
    from rich.table import Table

    from hoflon_cli.evaluate.metrics import metric_columns, metric_label

    metrics, historical, art = result.metrics, result.historical, result.artifact
    strategy, episodes, seed = art.config["strategy"], metrics["n_episodes"], art.seed
    change = f" on {art.config['transition']}" if "transition" in art.config else ""
    title = (
        f"{spec.id}: {strategy}{change}, {episodes} {_stream(art)} episodes (seed {seed}) vs "
        "the historical "
        "dataset"
    )
    table = Table(title=title, title_justify="left")
    for column in ("metric", "mean ± std", "min", "max", "historical mean", "historical best"):
        table.add_column(column, justify="left" if column == "metric" else "right")
    best = historical.get("best") or {}
    for column in metric_columns(spec):
        m, h = metrics.get(column), historical.get(column) or {}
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
    _render_footer(result)


def _render_changes(spec: Any, result: Any) -> None:
    """A rollout of several grade changes: each change's reward beside its logged runs'."""
    from rich.table import Table

    art, metrics = result.artifact, result.metrics
    summary = art.extra.get("dataset_summary") or {}
    unseen = set(art.config.get("unseen") or ())
    title = (
        f"{spec.id}: {art.config['strategy']} on {len(art.config['transitions'])} grade changes, "
        f"{metrics['n_episodes'] // len(art.config['transitions'])} {_stream(art)} episodes each "
        f"(seed {art.seed}); * = no logged runs of the change"
    )
    table = Table(title=title, title_justify="left")
    for column in ("change", "mean ± std", "median", "lowest", "logged mean", "logged best"):
        table.add_column(column, justify="left" if column == "change" else "right")
    for label, m in metrics["by_transition"].items():
        logged = (summary.get(label) or {}).get("cumulative_reward") or {}
        best = ((summary.get(label) or {}).get("best") or {}).get("cumulative_reward")
        table.add_row(
            label + (" *" if label in unseen else ""),
            f"{m['mean']:.1f} ± {m['std']:.1f}" if m["n"] else "—",
            f"{m['median']:.1f}" if m["n"] else "—",
            f"{m['min']:.1f}" if m["n"] else "—",
            f"{logged['mean']:.1f}" if "mean" in logged else "—",
            f"{best:.1f}" if best is not None else "—",
        )
    console.print(table)
    reward = metrics.get("cumulative_reward")
    if reward:
        console.print(f"all changes: {reward['mean']:.1f} ± {reward['std']:.1f}")
    _render_footer(result)


def _stream(art: Any) -> str:
    """Which episodes a rollout ran: "evaluation" or "validation"."""
    return str(art.config.get("purpose", "evaluation"))


def _render_footer(result: Any) -> None:
    metrics = result.metrics
    if "solve_ms" in metrics:
        s = metrics["solve_ms"]
        console.print(
            f"solve time per step: mean {s['mean']:.2f} ms, median {s['median']:.2f} ms, "
            f"max {s['max']:.2f} ms"
        )
    limits = result.artifact.config.get("safety_limits") or []
    if limits and "violations" in metrics:
        v = metrics["violations"]
        console.print(
            f"safety limits ({', '.join(limits)}): crossed in {v['episodes']} episode(s), "
            f"{v['steps']} step(s)"
        )
    if not result.historical and "transition" in result.artifact.config:
        err_console.print(
            f"[yellow]{result.models.dataset.id} has no runs of "
            f"{result.artifact.config['transition']}: no historical figures to compare[/]"
        )
    if metrics["n_not_ok"]:
        err_console.print(
            f"[yellow]{metrics['n_not_ok']} episode(s) did not finish cleanly; "
            "see episodes.parquet[/]"
        )
    spread = _critic_spread(result)
    if spread:
        console.print(spread)
    console.print(f"rollout {result.artifact.id} ({', '.join(result.models.ids().values())})")
    err_console.print(f"stored in {result.artifact.path}")


def _critic_spread(result: Any) -> str | None:
    """What HOFLON's critic term was when its critic has a spread (an ensemble, a sparse GP)."""
    critic = result.models.critic
    if critic is None or "control" not in result.artifact.config:
        return None
    metrics = critic.metrics
    if metrics.get("model") == "sparse-gp":
        kind = f"a sparse GP ({metrics.get('inducing')} inducing inputs)"
    elif metrics.get("members", 1) > 1:
        kind = f"an ensemble of {metrics['members']}"
    else:
        return None
    kappa = result.artifact.config["control"].get("kappa", 0.0)
    return f"critic: {kind}, scored mean − κ·spread with κ = {kappa:g}"
