"""``hoflon simulate`` and ``hoflon generate-data``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from hoflon_cli.cli.common import (
    emit,
    err_console,
    key_value_table,
    open_store,
    plant_spec,
    tag_new_artifact,
)
from hoflon_cli.cli.common import progress as progress_bar
from hoflon_cli.errors import HoflonError, PlantError

__all__ = ["simulate", "generate_data"]

PLANT_HELP = "Plant: poly (polymerization-cstr) or paper (paper-machine)."


def _parse_action(text: str, spec: Any) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise PlantError(f"--action must be comma-separated numbers, got {text!r}") from None
    names = [s.name for s in spec.actions]
    if len(values) != len(names):
        raise PlantError(
            f"--action needs {len(names)} values ({', '.join(names)}) for {spec.id}, got {len(values)}"
        )
    for value, signal in zip(values, spec.actions, strict=True):
        if not (signal.low <= value <= signal.high):
            raise PlantError(
                f"--action {signal.name}={value:g} is outside its bounds "
                f"[{signal.low:g}, {signal.high:g}] (scaled units)"
            )
    return values


PLOT_SUFFIXES = (".png", ".pdf")


def _check_output(path: Path, option: str, suffixes: tuple[str, ...] | None = None) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    if path.is_dir():
        raise HoflonError(f"{option} {path} is a directory; give a file name")
    if not path.parent.is_dir():
        raise HoflonError(f"{option} {path}: the directory {path.parent} does not exist")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise HoflonError(
            f"{option} {path}: unsupported file type '{path.suffix or '(none)'}' "
            f"(use {' or '.join(suffixes)})"
        )


def simulate(
    ctx: typer.Context,
    plant: str = typer.Option(..., "--plant", "-p", help=PLANT_HELP),
    policy: str = typer.Option("pi", "--policy", help="Behaviour: pi (historical PI) or constant."),
    steps: int = typer.Option(
        None, "--steps", help="Number of steps [default: the plant's horizon]."
    ),
    seed: int = typer.Option(
        0, "--seed", help="Seed: same seed, same episode (= run 0 of generate-data --seed S)."
    ),
    action: str = typer.Option(
        None,
        "--action",
        help="With --policy constant: scaled action, comma-separated (e.g. 0.5,0.5).",
    ),
    out: Path = typer.Option(None, "--out", help="Write the trajectory as Parquet here."),
    plot: Path = typer.Option(
        None, "--plot", help="Save a PNG (or PDF) of CVs (with set-points) and MVs."
    ),
) -> None:
    """Run one episode of a plant and print a summary in physical units.

    Example: hoflon simulate --plant poly --policy pi --seed 3 --plot traj.png
    """
    from hoflon_cli.data.generate import simulate_episode
    from hoflon_cli.evaluate.metrics import episode_metrics

    spec = plant_spec(plant)
    if policy not in ("pi", "constant"):
        raise HoflonError(f"unknown --policy {policy!r} (choose pi or constant)")
    if steps is not None and steps < 1:
        raise HoflonError(f"--steps must be at least 1, got {steps}")
    if action is not None and policy != "constant":
        raise HoflonError("--action goes with --policy constant")
    constant = _parse_action(action, spec) if action is not None else None
    if policy == "constant" and constant is None:
        names = ",".join(s.name for s in spec.actions)
        raise HoflonError(f"--policy constant needs --action ({names}, scaled units)")
    if out is not None:
        _check_output(out, "--out")
    if plot is not None:
        _check_output(plot, "--plot", PLOT_SUFFIXES)
    frame = simulate_episode(spec, policy=policy, seed=seed, n_steps=steps, action=constant)
    metrics = episode_metrics(frame, spec).iloc[0]
    last = frame.iloc[-1]
    finals = {
        s.name: {"value": float(s.to_physical(last[s.name])), "unit": s.unit}
        for s in spec.observations
    }
    result = {
        "plant": spec.id,
        "policy": policy,
        "seed": seed,
        "steps": int(len(frame)),
        "cumulative_reward": float(metrics["cumulative_reward"]),
        "rmse": {name: float(metrics[f"rmse_{name}"]) for name in spec.errors},
        "final": finals,
    }
    if out is not None:
        from hoflon_cli.data.io import write_dataset

        write_dataset(frame, {"plant": spec.id, "policy": policy, "seed": seed}, out)
        result["out"] = str(out)
    if plot is not None:
        from hoflon_cli.report.figures import save_figure, trajectory_figure

        fig = trajectory_figure(
            spec, [(policy, frame)], title=f"{spec.title}: {policy}, seed {seed}"
        )
        save_figure(fig, plot)
        result["plot"] = str(plot)

    def render() -> None:
        rows = [(f"final {k}", f"{v['value']:.4g} {v['unit']}") for k, v in finals.items()]
        rows.append(("cumulative reward", f"{result['cumulative_reward']:.1f}"))
        tracked = dict(zip(spec.errors, spec.tracked, strict=True))
        rows += [(f"RMSE e({tracked[n]}) (scaled)", f"{v:.4f}") for n, v in result["rmse"].items()]
        for key in ("out", "plot"):
            if key in result:
                rows.append((key, result[key]))
        key_value_table(f"{spec.id} — {policy}, seed {seed}, {len(frame)} steps", rows)

    emit(ctx, result, render)


def generate_data(
    ctx: typer.Context,
    plant: str = typer.Option(..., "--plant", "-p", help=PLANT_HELP),
    runs: int = typer.Option(100, "--runs", help="Number of historical runs (episodes)."),
    seed: int = typer.Option(
        0, "--seed", help="Root seed; run r uses SeedSequence(seed).spawn(runs)[r]."
    ),
    jobs: int = typer.Option(
        1, "--jobs", "-j", help="Parallel worker processes (results do not depend on it)."
    ),
    tag: str = typer.Option(
        None, "--tag", help="Also tag the new dataset artifact with this name."
    ),
    backend: str = typer.Option(
        "local", "--backend", help="Where chunks run: local (joblib) or dask (same results)."
    ),
    scheduler: str = typer.Option(
        None,
        "--scheduler",
        help="Dask scheduler address (with --backend dask; default: a local cluster).",
    ),
) -> None:
    """Generate the historical dataset of randomized-gain PI runs as a dataset artifact.

    Example: hoflon generate-data --plant paper --runs 100 --seed 0
    """
    from hoflon_cli.data.generate import generate_dataset
    from hoflon_cli.data.io import DATASET_FILE, write_dataset
    from hoflon_cli.evaluate.metrics import episode_metrics, summarize

    spec = plant_spec(plant)
    if runs < 1:
        raise HoflonError(f"--runs must be at least 1, got {runs}")
    if jobs < 1:
        raise HoflonError(f"--jobs must be at least 1, got {jobs}")
    from hoflon_cli.parallel import check_backend

    check_backend(backend, scheduler)
    store = open_store(ctx)
    if tag is not None:
        from hoflon_cli.store import check_tag_name

        check_tag_name(tag)
        store.tags("dataset", spec.id)  # a corrupt tags file fails now, not after the commit
    store.check_writable("dataset", spec.id)  # before the simulation, not after it
    with progress_bar(f"{spec.short}: generating", total=runs) as advance:
        generated = generate_dataset(
            spec, runs, seed, jobs=jobs, progress=advance, backend=backend, scheduler=scheduler
        )
    per_run = episode_metrics(generated.frame, spec)
    summary = summarize(per_run, spec)
    metrics = {
        "rows": int(len(generated.frame)),
        "n_runs": runs,
        **{k: v.to_dict() for k, v in summary["metrics"].items()},
        "best": summary["best"],
    }
    config = {
        "plant": spec.id,
        "n_runs": runs,
        "seed": seed,
        "policy": generated.metadata.get("policy"),
    }
    with store.create(
        kind="dataset", plant=spec.id, config=config, seed=seed, parents=[]
    ) as writer:
        write_dataset(generated.frame, generated.metadata, writer.path / DATASET_FILE)
        writer.metrics.update(metrics)
        writer.extra["plant_spec"] = spec.to_dict()
    artifact = writer.artifact
    if tag is not None:
        tag_new_artifact(store, artifact.id, tag)
    result = {"artifact": artifact.id, "path": str(artifact.path), "tag": tag, **metrics}

    def render() -> None:
        reward = summary["metrics"]["cumulative_reward"]
        best = summary["best"]
        rows = [
            ("artifact", artifact.id),
            ("rows", f"{metrics['rows']:,} ({runs} runs × {spec.n_steps} steps)"),
            ("cumulative reward", f"{reward.mean:.1f} ± {reward.std:.1f}"),
            ("best run", f"run {best['run_id']}: {best['cumulative_reward']:.1f}"),
        ]
        for name, tracked in zip(spec.errors, spec.tracked, strict=True):
            m = summary["metrics"][f"rmse_{name}"]
            rows.append((f"RMSE e({tracked}) (scaled)", f"{m.mean:.4f} ± {m.std:.4f}"))
        if tag:
            rows.append(("tag", tag))
        key_value_table(f"{spec.id}: historical dataset (seed {seed})", rows)
        err_console.print(f"stored in {artifact.path}")

    emit(ctx, result, render)
