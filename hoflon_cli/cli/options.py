"""Options shared by several commands (one definition each, so their help reads the same)."""

from __future__ import annotations

from pathlib import Path

import typer

__all__ = [
    "PLANT",
    "DATASET",
    "CONFIG",
    "SEED",
    "PROFILE",
    "JOBS",
    "BACKEND",
    "SCHEDULER",
    "TAG",
    "ARTIFACT",
    "CRITIC",
    "AAE",
    "IQL",
    "SOLVER",
    "TRANSITION",
]

PLANT = typer.Option(
    ...,
    "--plant",
    "-p",
    help="Plant: poly or paper (or the long ids), a plant description .toml, or a plant "
    "imported with import-data.",
)
DATASET = typer.Option(
    "latest",
    "--dataset",
    "-d",
    help="Dataset: latest, vN, a tag, an artifact id, or a .parquet file.",
)
CONFIG: Path = typer.Option(
    None, "--config", "-c", help="TOML file whose \\[section] tables override the defaults."
)
SEED = typer.Option(0, "--seed", help="Seed (same seed, same result).")
PROFILE = typer.Option(
    None, "--profile", help="Named settings overlay, e.g. 'small' for a seconds-long toy run."
)
JOBS = typer.Option(1, "--jobs", "-j", help="Parallel workers (results do not depend on it).")
BACKEND = typer.Option(
    "local", "--backend", help="Where chunks run: local (joblib) or dask (same results)."
)
SCHEDULER = typer.Option(
    None,
    "--scheduler",
    help="Dask scheduler address (with --backend dask; default: a local cluster).",
)
TAG = typer.Option(None, "--tag", help="Also tag the new artifact with this name.")
ARTIFACT = typer.Option(
    "latest",
    "--artifact",
    "-a",
    help="latest: the newest models (critic + AAE of one dataset); or a dataset ref (vN, tag, "
    "id): the newest models trained on it.",
)
CRITIC = typer.Option(None, "--critic", help="Explicit critic artifact (vN, tag or id).")
AAE = typer.Option(None, "--aae", help="Explicit AAE artifact (vN, tag or id).")
IQL = typer.Option(None, "--iql", help="Explicit IQL artifact (vN, tag or id).")
SOLVER = typer.Option(
    None, "--solver", help="HOFLON solver: batched (fast, default) or portfolio (the authors')."
)
TRANSITION = typer.Option(
    None,
    "--transition",
    metavar="FROM-TO",
    help="Grade change of a plant with grades, e.g. C-F (paper: grades A to G) \\[default: A-D].",
)
