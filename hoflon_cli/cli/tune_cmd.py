"""``hoflon tune``: search HOFLON's control settings on validation episodes (docs/method.md §13)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from hoflon_cli.cli import options
from hoflon_cli.cli.common import console, emit, err_console, open_store, progress, resolve_plant

__all__ = ["tune"]

ARTIFACT = typer.Option(
    None,
    "--artifact",
    "-a",
    help="Models: latest (the newest critic + AAE of one dataset) or a dataset ref (vN, tag, id) "
    "\\[default: latest; with --resume, the study's].",
    show_default=False,
)
SPACE = typer.Option(
    None,
    "--space",
    help="Search space: a TOML file, or poly / paper (the shipped spaces, hoflon_cli/configs/tune) "
    "\\[default: the plant's shipped space].",
    show_default=False,
)
TRIALS = typer.Option(..., "--trials", "-t", help="Trials to run (with --resume: more trials).")
EPISODES = typer.Option(
    None,
    "--episodes",
    "-n",
    help="Validation episodes per trial \\[default: 4].",
    show_default=False,
)
SEED = typer.Option(
    None,
    "--seed",
    help="Root seed of the validation episodes and the sampler \\[default: 0].",
    show_default=False,
)
BATCH = typer.Option(
    None,
    "--batch-size",
    help="Trials asked together and run in parallel; the study depends on it, not on --jobs "
    "\\[default: 4].",
    show_default=False,
)
STARTUP = typer.Option(
    None,
    "--startup-trials",
    help="Seeded random trials before TPE models the results \\[default: 10].",
    show_default=False,
)
STEPS = typer.Option(None, "--steps", help="Episode length \\[default: the plant's horizon].")
RESUME = typer.Option(
    None, "--resume", help="Continue the study of this tuning artifact (vN, tag or id)."
)
TRANSITIONS = typer.Option(
    None,
    "--transitions",
    metavar="all|logged|LIST",
    help="Score each trial on --episodes validation episodes of every listed grade change "
    "(paper: all; logged: those the models' dataset has runs of; or a list such as A-D,C-F): "
    "settings for one controller of them all.",
)
WRITE = typer.Option(
    None, "--write-config", help="Also write the best settings here (for control --config)."
)


def tune(
    ctx: typer.Context,
    plant: str = options.PLANT,
    artifact: str = ARTIFACT,
    critic: str = options.CRITIC,
    aae: str = options.AAE,
    space: str = SPACE,
    trials: int = TRIALS,
    episodes: int = EPISODES,
    seed: int = SEED,
    jobs: int = options.JOBS,
    backend: str = options.BACKEND,
    scheduler: str = options.SCHEDULER,
    batch_size: int = BATCH,
    startup_trials: int = STARTUP,
    config: Path = options.CONFIG,
    profile: str = options.PROFILE,
    steps: int = STEPS,
    resume: str = RESUME,
    write_config: Path = WRITE,
    tag: str = options.TAG,
    transitions: str = TRANSITIONS,
) -> None:
    """Search the \\[control] settings a space names on validation episodes (Optuna TPE).

    The shipped spaces search w_AE, w_dU and the solver budget; w_Q stays fixed as the scale.
    Example: hoflon tune --plant poly --trials 40 --jobs 2 --write-config tuned.toml
    """
    from hoflon_cli.jobs.tune import tune as run

    definition = resolve_plant(ctx, plant)
    with _interruption():
        result = run(
            open_store(ctx), definition, trials=trials, space=space, artifact=artifact,
            critic=critic, aae=aae, episodes=episodes, seed=seed, jobs=jobs, backend=backend,
            scheduler=scheduler, batch_size=batch_size, startup_trials=startup_trials,
            config_path=config, profile=profile, steps=steps, resume=resume,
            write_config=write_config, tag=tag, progress=progress, transitions=transitions,
        )  # fmt: skip
    emit(ctx, _data(result), lambda: _render(result))


@contextmanager
def _interruption() -> Iterator[None]:
    """Ctrl-C: one line saying what was kept (and how to go on), exit 130."""
    from hoflon_cli.jobs.tune import TuneInterrupted

    try:
        yield
    except TuneInterrupted as err:  # the finished batches are stored
        message = str(err).removeprefix("interrupted: ")
        err_console.print(f"[bold red]interrupted:[/] {escape(message)}", soft_wrap=True)
        raise typer.Exit(err.exit_code) from None
    except KeyboardInterrupt:
        err_console.print(
            "[bold red]interrupted[/] before a batch of trials finished: nothing stored"
        )
        raise typer.Exit(130) from None


def _data(result: Any) -> dict[str, Any]:
    art = result.artifact
    return {
        "artifact": art.id, "path": str(art.path), "best": result.best,
        "n_trials": len(result.trials), "n_new_trials": result.n_new,
        "command": art.config["command"],
        "config": str(result.config_path) if result.config_path else None,
        "trials": result.trials.to_dict("records"),
    }  # fmt: skip


def _table(result: Any) -> Any:
    from rich.table import Table

    art, table, best = result.artifact, result.trials, result.best
    names = [p["name"] for p in art.config["space"]]
    title = (
        f"{art.plant}: {len(table)} trials ({result.n_new} new), "
        f"{art.config['n_episodes']} validation episodes each (seed {art.seed})"
    )
    out = Table(title=title, title_justify="left")
    for column in (
        "trial",
        "mean",
        "median",
        "lowest",
        *[n.removeprefix("control.") for n in names],
    ):
        out.add_column(column, justify="right")
    shown = table if len(table) <= 30 else table.nlargest(15, "reward_mean").sort_values("trial")
    for row in shown.to_dict("records"):
        failed = row["state"] != "complete"
        mark = "*" if best and row["trial"] == best["trial"] else ""
        out.add_row(
            f"{row['trial']}{mark}",
            "failed" if failed else f"{row['reward_mean']:.1f}",
            "–" if failed else f"{row['reward_median']:.1f}",
            "–" if failed else f"{row['reward_min']:.1f}",
            *[_cell(row[n]) for n in names],
        )
    return out, len(shown) < len(table)


def _render(result: Any) -> None:
    art, best = result.artifact, result.best
    out, cut = _table(result)
    console.print(out)
    if cut:
        console.print(f"the 15 best of {len(result.trials)} trials; all are in trials.parquet")
    if best is None:
        err_console.print("[yellow]every trial failed: no settings chosen[/]")
    else:
        settings = ", ".join(
            f"{k.removeprefix('control.')}={_cell(v)}" for k, v in best["settings"].items()
        )
        console.print(f"best: trial {best['trial']}, mean {best['reward_mean']:.1f}: {settings}")
    if result.config_path is not None:
        console.print(f"settings written to {result.config_path} (hoflon control --config)")
    console.print(f"tuning {art.id}; redo: {art.config['command']}")
    err_console.print(f"stored in {art.path}")


def _cell(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)
