"""``hoflon stress``: every strategy on the same drifted, faulty plants (docs/method.md §12)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import console, emit, open_store, progress, resolve_plant

__all__ = ["stress"]

LEVEL = typer.Option(
    "medium",
    "--level",
    help="Perturbation level: easy, medium, hard, nominal, or a level file (.toml).",
)
POLICIES = typer.Option(
    None,
    "--policies",
    help="Strategies, comma-separated (hoflon, iql, pi, oracle, hoflon-supervised) "
    "\\[default: hoflon,iql,pi,oracle].",
    show_default=False,
)
SUPERVISED = typer.Option(
    False, "--supervised", help="Also run HOFLON behind the safety supervisor of `hoflon serve`."
)
EPISODES = typer.Option(100, "--episodes", "-n", help="Number of perturbed evaluation episodes.")
EVAL_SEED = typer.Option(0, "--seed", help="Evaluation root seed (the perturbations follow it).")
STEPS = typer.Option(None, "--steps", help="Episode length \\[default: the plant's horizon].")
ORACLE_EPISODES = typer.Option(
    None,
    "--oracle-episodes",
    help="Run the oracle on the first N episodes only (its ceiling is costly on the CSTR, where "
    "every perturbed episode needs its own plans) \\[default: all].",
    show_default=False,
)
KEEP_STEPS = typer.Option(False, "--keep-steps", help="Also store every step of every episode.")


def stress(
    ctx: typer.Context,
    plant: str = options.PLANT,
    artifact: str = options.ARTIFACT,
    level: str = LEVEL,
    episodes: int = EPISODES,
    policies: str = POLICIES,
    supervised: bool = SUPERVISED,
    seed: int = EVAL_SEED,
    jobs: int = options.JOBS,
    config: Path = options.CONFIG,
    profile: str = options.PROFILE,
    steps: int = STEPS,
    keep_steps: bool = KEEP_STEPS,
    oracle_episodes: int = ORACLE_EPISODES,
    tag: str = options.TAG,
) -> None:
    """Run the frozen strategies on the same perturbed episodes and store a stress artifact.

    Example: hoflon stress --plant poly --artifact latest --level medium --episodes 100 --supervised
    """
    from hoflon_cli.jobs.stress import parse_policies
    from hoflon_cli.jobs.stress import stress as run

    definition = resolve_plant(ctx, plant)
    chosen = parse_policies(policies, supervised)
    result = run(
        open_store(ctx), definition, level, policies=chosen, episodes=episodes, seed=seed,
        jobs=jobs, artifact=artifact, config_path=config, profile=profile, steps=steps,
        keep_steps=keep_steps, oracle_episodes=oracle_episodes, tag=tag, progress=progress,
    )  # fmt: skip
    art = result.artifact
    data = {"artifact": art.id, "path": str(art.path), "summary": result.summary}
    emit(ctx, data, lambda: _render(result.summary, art.id))


def _cell(entry: dict[str, Any], *keys: str, fmt: str = "{:.1f}") -> str:
    value: Any = entry
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return "–"
        value = value[key]
    return fmt.format(value)


def _render(summary: dict[str, Any], artifact: str) -> None:
    from rich.table import Table

    level = summary["level"]["name"]
    title = f"{summary['plant']}: stress level {level}, {summary['n_episodes']} episodes"
    table = Table(title=title, title_justify="left")
    columns = ("strategy", "median", "p10", "min", "vs PI (median Δ)", "beats PI",
               "÷ nominal", "violations (episodes)", "fallback")  # fmt: skip
    for column in columns:
        table.add_column(column, justify="left" if column == "strategy" else "right")
    for name, entry in summary["strategies"].items():
        fallback = entry.get("fallback")
        fb = "–"
        if fallback:
            top = ", ".join(f"{k} {v}" for k, v in list(fallback["reasons"].items())[:2])
            fb = f"{100 * fallback['share']:.0f}% ({top})" if top else "0%"
        table.add_row(
            name,
            _cell(entry, "reward", "median"),
            _cell(entry, "reward", "p10"),
            _cell(entry, "reward", "min"),
            _cell(entry, "median_minus_pi", fmt="{:+.1f}"),
            _cell(entry, "wins_over_pi", fmt="{:.0%}"),
            _cell(entry, "retained_vs_nominal", fmt="{:.2f}"),
            _cell(entry, "violations", "episodes", fmt="{:d}"),
            fb,
        )
    console.print(table)
    limits = ", ".join(summary["safety_limits"]) or "none declared"
    console.print(f"safety limits: {limits}")
    n_oracle = summary.get("oracle_episodes", 0)
    if 0 < n_oracle < summary["n_episodes"]:
        console.print(f"the oracle ran on the first {n_oracle} episodes; its columns compare those")
    from hoflon_cli.jobs.stress import describe_losses

    losses = describe_losses(summary.get("losses") or {})
    if losses:
        console.print(losses)
    console.print(f"stored {artifact}")
