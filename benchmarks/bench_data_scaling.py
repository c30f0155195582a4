"""Benchmark: how much data is enough — HOFLON's reward and the critic's R² against the logged runs.

For each plant and each number N of logged runs (``--runs``): a dataset of N behaviour-PI runs
(:func:`hoflon_cli.jobs.data.generate`, seed ``--seed``), a critic, AAE and IQL trained on it
(:func:`hoflon_cli.jobs.train.train`, the shipped settings or ``--profile``, which also sets
HOFLON's control settings as ``make smoke`` does), then HOFLON and IQL on the same
``--episodes`` evaluation episodes (:func:`hoflon_cli.jobs.control.control`, seed
``--seed``: the plant's evaluation streams, the same episodes for every N). Recorded per point:
HOFLON's and IQL's mean, median and lowest episode, the critic's hold-out R² (its artifact's
``r2_holdout_runs``), the best logged run and the logged runs' median, and the wall time of
every stage. One JSON document goes to stdout (per plant, per N), progress to stderr, and one
figure per plant (``data_scaling_<plant>.png``) into ``--out``.

The datasets are nested: run r of a dataset with root seed s is simulated from
``SeedSequence(s, spawn_key=(r,))`` whatever the number of runs, and an episode's numbers do not
depend on its batch (``hoflon_cli/data/generate.py``), so the dataset of N runs is the first N
runs of the largest one and the points differ only by the amount of data. The sweep checks it
(``prefix_of_largest`` per point, ``nested`` per plant).

Small datasets: the models hold out their last runs (``holdout_runs``, 5 in the shipped
settings) and train on the rest. Where that is more than ``ceil(0.2 N)`` runs (the shipped 5
of 10), the point holds out ``ceil(0.2 N)`` runs instead (``holdout_fraction = 0.2``
in a config file beside the sweep, the same for the critic, the AAE and IQL; ``holdout`` of the
point says which were changed), so a 10-run point trains on 8 runs, not 5; its R² is then the
fit on 2 runs, a rough figure. Hold-out runs are the dataset's last runs, so the R² of
different N is measured on different runs.

Each plant's results are committed as a ``scaling`` artifact (:mod:`hoflon_cli.jobs.scaling`),
which ``hoflon report`` shows in its section "How much data is enough": in the sweep's store
(``--store``, default a temporary one, deleted at the end unless ``--keep``), or with
``--report-store DIR`` in that store instead (e.g. ``artifacts``, the store the report reads),
so the sweep's own datasets, models and rollouts do not become that store's newest. The sweep
writes them as every job does, so ``--store`` should not be a store whose newest models matter.

Usage::

    .venv/bin/python benchmarks/bench_data_scaling.py --plants poly --jobs 1 \\
        --report-store artifacts --out /tmp
    .venv/bin/python benchmarks/bench_data_scaling.py --plants poly paper --runs 10 25 50 \\
        --episodes 4 --profile small
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

__all__ = ["MAX_HOLDOUT_SHARE", "holdout_overrides", "sweep", "main"]

MAX_HOLDOUT_SHARE = 0.2
"""The largest share of a dataset's runs a model may hold out; beyond it, this share."""

MODEL_KINDS = ("critic", "aae", "iql")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def holdout_overrides(plant: Any, n_runs: int, profile: str | None) -> dict[str, dict[str, Any]]:
    """Per model kind, its hold-out for a dataset of ``n_runs`` runs (module docstring).

    Returns ``{kind: {"holdout_runs": k, "holdout_fraction": f, "override": bool}}``: the
    shipped (or profile's) values, or ``holdout_fraction = MAX_HOLDOUT_SHARE`` where those hold
    out more runs than ``ceil(MAX_HOLDOUT_SHARE * n_runs)``.
    """
    from hoflon_cli.config import load_config
    from hoflon_cli.learn.aae import AAEConfig
    from hoflon_cli.learn.critic import CriticConfig
    from hoflon_cli.learn.iql import IQLConfig

    out = {}
    for kind, cls in zip(MODEL_KINDS, (CriticConfig, AAEConfig, IQLConfig), strict=True):
        config = load_config(cls, plant, kind, profile=profile)
        fraction = float(config.holdout_fraction)
        held = math.ceil(fraction * n_runs) if fraction > 0 else int(config.holdout_runs)
        override = held > max(1, math.ceil(MAX_HOLDOUT_SHARE * n_runs))
        out[kind] = {
            "holdout_runs": int(config.holdout_runs),
            "holdout_fraction": MAX_HOLDOUT_SHARE if override else fraction,
            "override": override,
        }
    return out


def _override_file(holdout: dict[str, dict[str, Any]], directory: Path, n_runs: int) -> Path | None:
    """A config file with the overridden hold-outs (None when nothing is overridden)."""
    lines = []
    for kind, entry in holdout.items():
        if entry["override"]:
            lines += [f"[{kind}]", f"holdout_fraction = {entry['holdout_fraction']!r}", ""]
    if not lines:
        return None
    path = directory / f"holdout_{n_runs}.toml"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _rewards(artifact: Any, logged_median: float) -> dict[str, Any]:
    """Mean, median and lowest reward of a rollout's finished episodes, and how many episodes
    scored below the logged runs' median (an episode that did not finish counts as below)."""
    import pandas as pd

    table = pd.read_parquet(artifact.file("episodes.parquet"))
    ok = table.loc[table["status"] == "ok", "cumulative_reward"].astype(float)
    finite = ok[ok.map(math.isfinite)]
    stats = {
        "n_episodes": int(len(table)),
        "n_ok": int(len(ok)),
        "n_below_logged_median": int(len(table) - (finite >= logged_median).sum()),
    }
    if finite.empty:
        return {**stats, "mean": None, "median": None, "lowest": None}
    return {
        **stats,
        "mean": float(finite.mean()),
        "median": float(finite.median()),
        "lowest": float(finite.min()),
    }


def _frame(artifact: Any, spec: Any) -> Any:
    from hoflon_cli.data.io import DATASET_FILE, read_dataset

    return read_dataset(artifact.file(DATASET_FILE), spec)[0]


def _logged(frame: Any, spec: Any) -> dict[str, float]:
    """The best logged run's reward, the logged runs' median and mean."""
    from hoflon_cli.evaluate.metrics import REWARD, episode_metrics

    reward = episode_metrics(frame, spec)[REWARD].astype(float)
    return {
        "best": float(reward.max()),
        "median": float(reward.median()),
        "mean": float(reward.mean()),
    }


@contextlib.contextmanager
def _timed(seconds: dict[str, float], stage: str) -> Iterator[None]:
    """Record the wall time of the block as ``seconds[stage]``."""
    started = time.perf_counter()
    yield
    seconds[stage] = round(time.perf_counter() - started, 2)


def _point(
    store: Any,
    plant: Any,
    dataset: Any,
    n_runs: int,
    logged: dict[str, float],
    config_dir: Path,
    settings: dict[str, Any],
    say: Callable[[str], None],
) -> dict[str, Any]:
    """Train the three models on ``dataset`` and run HOFLON and IQL with them: one point."""
    from hoflon_cli.jobs.control import control
    from hoflon_cli.jobs.train import train

    short, profile, seed = plant.spec.short, settings["profile"], settings["seed"]
    holdout = holdout_overrides(plant, n_runs, profile)
    config_path = _override_file(holdout, config_dir, n_runs)
    ids: dict[str, str] = {"dataset": dataset.id}
    seconds: dict[str, float] = {}
    metrics: dict[str, dict[str, Any]] = {}
    for kind in MODEL_KINDS:
        with _timed(seconds, kind):
            trained = train(store, plant, kind, dataset=dataset.id, config_path=config_path,
                            seed=seed, profile=profile)  # fmt: skip
        ids[kind], metrics[kind] = trained.artifact.id, trained.metrics
        say(f"[{short} N={n_runs}] {kind} {ids[kind]} in {seconds[kind]} s")
    rewards: dict[str, dict[str, Any]] = {}
    for strategy in ("hoflon", "iql"):
        stage = f"{strategy}_episodes"
        with _timed(seconds, stage):
            rollout = control(
                store, plant, strategy, episodes=settings["episodes"], seed=seed,
                jobs=settings["jobs"], critic=ids["critic"], aae=ids["aae"], iql=ids["iql"],
                profile=profile, steps=settings["steps"],
            )  # fmt: skip
        ids[f"rollout_{strategy}"] = rollout.artifact.id
        rewards[strategy] = _rewards(rollout.artifact, logged["median"])
        median = rewards[strategy]["median"]
        say(
            f"[{short} N={n_runs}] {strategy}: median "
            f"{'—' if median is None else f'{median:.1f}'} over {settings['episodes']} "
            f"episodes in {seconds[stage]} s"
        )
    critic = metrics["critic"]
    return {
        "n_runs": n_runs,
        "artifacts": ids,
        "holdout": holdout,
        "critic": {
            key: critic.get(key)
            for key in ("r2_holdout_runs", "r2_train", "n_train_runs", "n_test_runs")
        },
        **rewards,
        "seconds": seconds,
    }


def sweep(
    store: Any,
    plant: Any,
    runs: list[int],
    *,
    seed: int = 0,
    episodes: int = 20,
    jobs: int = 1,
    profile: str | None = None,
    steps: int | None = None,
    say: Callable[[str], None] = _say,
) -> tuple[dict[str, Any], list[str]]:
    """One plant's sweep over ``runs`` in ``store``: (results, ids of every artifact it made).

    The results are the ``scaling.json`` of :mod:`hoflon_cli.report.scaling` (``steps``
    shortens the evaluation episodes, for tests).
    """
    from hoflon_cli.jobs.data import generate

    spec = plant.spec
    sizes = sorted(set(runs))
    if not sizes or sizes[0] < 2:
        raise SystemExit("--runs: every count must be at least 2 (one to train on, one held out)")
    settings = {"seed": seed, "episodes": episodes, "steps": steps, "profile": profile,
                "jobs": jobs}  # fmt: skip
    datasets: dict[int, Any] = {}
    generated: dict[str, float] = {}
    for n_runs in sizes:  # all datasets first: the largest is the reference of the others
        with _timed(generated, str(n_runs)):
            datasets[n_runs] = generate(store, plant, runs=n_runs, seed=seed, jobs=jobs).artifact
        say(f"[{spec.short} N={n_runs}] generated {datasets[n_runs].id} in "
            f"{generated[str(n_runs)]} s")  # fmt: skip
    largest = _frame(datasets[sizes[-1]], spec)
    made, points = [d.id for d in datasets.values()], []
    with tempfile.TemporaryDirectory(prefix="hoflon_scaling_") as config_dir:
        for n_runs in sizes:
            frame = _frame(datasets[n_runs], spec)
            logged = _logged(frame, spec)
            point = _point(store, plant, datasets[n_runs], n_runs, logged, Path(config_dir),
                           settings, say)  # fmt: skip
            prefix = largest[largest["run_id"] < n_runs].reset_index(drop=True)
            point["prefix_of_largest"] = bool(frame.equals(prefix))
            point["logged"] = logged
            seconds = {"generate": generated[str(n_runs)], **point["seconds"]}
            point["seconds"] = {**seconds, "total": round(sum(seconds.values()), 2)}
            made += [i for key, i in point["artifacts"].items() if key != "dataset"]
            points.append(point)
    results = {
        "plant": spec.id,
        "short": spec.short,
        "title": spec.title,
        "runs": sizes,
        **settings,
        "nested": all(p["prefix_of_largest"] for p in points),
        "max_holdout_share": MAX_HOLDOUT_SHARE,
        "points": points,
    }
    return results, made


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plants", nargs="+", default=["poly", "paper"])
    parser.add_argument("--runs", nargs="+", type=int, default=[10, 25, 50, 100, 200, 400])
    parser.add_argument("--episodes", type=int, default=20, help="evaluation episodes per point")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--store", type=Path, default=None, help="default: a temporary store")
    parser.add_argument("--keep", action="store_true", help="keep the temporary store")
    parser.add_argument("--report-store", type=Path, default=None,
                        help="commit the scaling artifacts here instead of in --store")  # fmt: skip
    parser.add_argument("--profile", default=None, help="training profile (e.g. small)")
    parser.add_argument("--steps", type=int, default=None, help="shorter evaluation episodes")
    parser.add_argument("--out", type=Path, default=Path("."), help="where the figures go")
    return parser


def main(argv: list[str] | None = None) -> int:
    import json

    from hoflon_cli.jobs.plants import resolve_plant
    from hoflon_cli.jobs.scaling import record_scaling, scaling_commit
    from hoflon_cli.jobs.store import open_store
    from hoflon_cli.jsonable import to_jsonable
    from hoflon_cli.report.figures import save_figure
    from hoflon_cli.report.scaling import scaling_figure

    args = _parser().parse_args(argv)
    if not args.out.is_dir():
        raise SystemExit(f"--out {args.out}: no such directory")
    root = args.store
    if root is None:
        root = Path(tempfile.mkdtemp(prefix="bench_data_scaling_")) / "store"
    store = open_store(root)
    target = open_store(args.report_store) if args.report_store is not None else store
    plants = [resolve_plant(name) for name in args.plants]
    commits = {p.spec.id: scaling_commit(target, p) for p in plants}  # checked before the work
    started = time.perf_counter()
    out: dict[str, Any] = {"plants": {}, "store": str(root), "cpu_count": os.cpu_count(),
                           "load_average_before": list(os.getloadavg())}  # fmt: skip
    try:
        for plant in plants:
            spec = plant.spec
            plant_started = time.perf_counter()
            results, made = sweep(
                store, plant, args.runs, seed=args.seed, episodes=args.episodes,
                jobs=args.jobs, profile=args.profile, steps=args.steps,
            )  # fmt: skip
            same_store = target is store
            recorded = record_scaling(
                commits[spec.id], plant, results, parents=made if same_store else [],
                extra={} if same_store else {"sweep_store": str(root), "sweep_artifacts": made},
            )  # fmt: skip
            figure = args.out / f"data_scaling_{spec.short}.png"
            save_figure(scaling_figure(recorded.results), figure)
            _say(f"[{spec.short}] recorded {recorded.artifact.id}; figure {figure}")
            out["plants"][spec.short] = {
                **recorded.results,
                "artifact": recorded.artifact.id,
                "figure": str(figure),
                "wall_s": round(time.perf_counter() - plant_started, 1),
            }
    finally:
        if args.store is None and not args.keep:
            import shutil

            shutil.rmtree(root.parent, ignore_errors=True)
            out["store"] = "temporary (deleted)"
    out["wall_s"] = round(time.perf_counter() - started, 1)
    out["load_average_after"] = list(os.getloadavg())
    json.dump(to_jsonable(out), sys.stdout, indent=2, allow_nan=False)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
