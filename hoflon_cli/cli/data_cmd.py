"""``hoflon simulate`` and ``hoflon generate-data``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli import options
from hoflon_cli.cli.common import emit, key_value_table, open_store, progress, resolve_plant, stored

__all__ = ["simulate", "generate_data"]

PLANT_HELP = "Plant: poly (polymerization-cstr) or paper (paper-machine)."
PLANT = typer.Option(..., "--plant", "-p", help=PLANT_HELP)
TRANSITIONS = typer.Option(
    None,
    "--transitions",
    metavar="all|LIST",
    help="A mixed dataset: runs of every grade change (all) or of a list such as A-D,C-F.",
)
RUNS_PER_TRANSITION = typer.Option(
    None, "--runs-per-transition", help="With --transitions: runs of each grade change."
)
HOLD_OUT = typer.Option(
    None,
    "--hold-out",
    help="With --transitions: this many of them, drawn by the seed, get no runs.",
)


def simulate(
    ctx: typer.Context,
    plant: str = PLANT,
    policy: str = typer.Option("pi", "--policy", help="Behaviour: pi (historical PI) or constant."),
    steps: int = typer.Option(None, "--steps", help="Steps \\[default: the plant's horizon]."),
    seed: int = typer.Option(
        0, "--seed", help="Seed: same seed, same episode (= run 0 of generate-data --seed S)."
    ),
    action: str = typer.Option(
        None, "--action", help="With --policy constant: scaled action, e.g. 0.5,0.5."
    ),
    out: Path = typer.Option(None, "--out", help="Write the trajectory as Parquet here."),
    plot: Path = typer.Option(None, "--plot", help="Save a PNG (or PDF) of CVs and MVs."),
    transition: str = options.TRANSITION,
) -> None:
    """Run one episode of a plant and print a summary in physical units.

    Example: hoflon simulate --plant paper --transition C-F --seed 3 --plot traj.png
    """
    from hoflon_cli.jobs.data import simulate as run

    definition = resolve_plant(ctx, plant)
    result = run(
        definition, policy=policy, seed=seed, steps=steps, action=action, out=out, plot=plot,
        transition=transition,
    )  # fmt: skip
    spec = definition.for_transition(transition).spec
    emit(ctx, result.summary, lambda: _render_simulation(spec, result.summary))


def _render_simulation(spec: Any, summary: dict[str, Any]) -> None:
    rows = [(f"final {k}", f"{v['value']:.4g} {v['unit']}") for k, v in summary["final"].items()]
    rows.append(("cumulative reward", f"{summary['cumulative_reward']:.1f}"))
    tracked = dict(zip(spec.errors, spec.tracked, strict=True))
    rows += [(f"RMSE e({tracked[n]}) (scaled)", f"{v:.4f}") for n, v in summary["rmse"].items()]
    rows += [(key, summary[key]) for key in ("out", "plot") if key in summary]
    change = f", {summary['transition']}" if "transition" in summary else ""
    title = (
        f"{spec.id}{change} — {summary['policy']}, seed {summary['seed']}, {summary['steps']} steps"
    )
    key_value_table(title, rows)


def generate_data(
    ctx: typer.Context,
    plant: str = PLANT,
    runs: int = typer.Option(
        None, "--runs", help="Number of historical runs (episodes) \\[default: 100]."
    ),
    seed: int = typer.Option(
        0, "--seed", help="Root seed: run r draws from child r of SeedSequence(seed)."
    ),
    jobs: int = options.JOBS,
    tag: str = options.TAG,
    backend: str = options.BACKEND,
    scheduler: str = options.SCHEDULER,
    transition: str = options.TRANSITION,
    transitions: str = TRANSITIONS,
    runs_per_transition: int = RUNS_PER_TRANSITION,
    hold_out: int = HOLD_OUT,
) -> None:
    """Generate the historical dataset of randomized-gain PI runs as a dataset artifact.

    Example: hoflon generate-data --plant paper --runs 100 --seed 0; a mixed dataset:
    hoflon generate-data --plant paper --transitions all --runs-per-transition 5 --hold-out 6
    """
    from hoflon_cli.jobs.data import generate

    definition = resolve_plant(ctx, plant)
    result = generate(
        open_store(ctx), definition, runs=runs, seed=seed, jobs=jobs, backend=backend,
        scheduler=scheduler, tag=tag, progress=progress, transition=transition,
        transitions=transitions, runs_per_transition=runs_per_transition, hold_out=hold_out,
    )  # fmt: skip
    data = {"artifact": result.artifact.id, "path": str(result.artifact.path), "tag": tag}
    emit(ctx, {**data, **result.metrics}, lambda: _render_dataset(definition.spec, result, tag))


def _render_dataset(spec: Any, result: Any, tag: str | None) -> None:
    summary, metrics = result.summary, result.metrics
    reward, best = summary["metrics"]["cumulative_reward"], summary["best"]
    config = result.artifact.config
    rows = [
        ("artifact", result.artifact.id),
        ("rows", f"{metrics['rows']:,} ({metrics['n_runs']} runs × {spec.n_steps} steps)"),
        ("cumulative reward", f"{reward.mean:.1f} ± {reward.std:.1f}"),
        ("best run", f"run {best['run_id']}: {best['cumulative_reward']:.1f}"),
    ]
    for name, tracked in zip(spec.errors, spec.tracked, strict=True):
        m = summary["metrics"][f"rmse_{name}"]
        rows.append((f"RMSE e({tracked}) (scaled)", f"{m.mean:.4f} ± {m.std:.4f}"))
    if "transition" in config:
        rows.append(("transition", config["transition"]))
    if "transitions" in config:
        each = f"{config['runs_per_transition']} runs each"
        rows.append(("transitions", f"{', '.join(metrics['transitions'])} ({each})"))
        rows.append(("held out", ", ".join(config["held_out"]) or "none"))
    if tag:
        rows.append(("tag", tag))
    seed = result.artifact.seed
    key_value_table(f"{spec.id}: historical dataset (seed {seed})", rows)
    stored(result.artifact)
