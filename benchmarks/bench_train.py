"""Training wall time and hold-out quality of the critic, the AAE and IQL: current path vs new.

Prints one JSON object on stdout. Every model is trained twice in the same run, on the same
dataset and seed, so the two timings share the machine's conditions (the load average is
recorded beside each timing):

- critic: XGBoost on one thread (the shipped ``n_jobs = 1``) and on two;
- aae: the module-call reference loop and the lean loop (``hoflon_cli/learn/aae_train.py``);
- iql: training predictions from a new walk of the trees (the former path) and from XGBoost's
  training cache, both on ``n_jobs`` threads (``--iql-jobs``).

For each pair it reports both times, their ratio, the headline hold-out metric of both (critic
R² on whole held-out runs; AAE test MSE, scaled and raw; IQL policy R² per action and Q̂'s R²)
and whether the two models are identical: the bytes of the saved XGBoost models, the AAE's
state_dict tensors and its ``weights.npz`` bytes. With ``--reference STORE`` the new path's
models are also compared with the v1 artifacts of a store trained on the same dataset (e.g. a
``make reproduce`` store of the previous code).

``--candidate MODEL:KEY=VALUE[,KEY=VALUE]`` (repeatable) also trains a configuration that changes
the model (e.g. ``iql:q.max_bin=128,v.max_bin=128``), with its time and quality, its speed-up
over the current path and whether its saved files equal the current path's (``iql:n_jobs=2``:
does a second thread change the model?).

Usage:
    .venv/bin/python benchmarks/bench_train.py --plant poly --n-runs 100
    .venv/bin/python benchmarks/bench_train.py --plant paper --profile small --models critic,iql
    .venv/bin/python benchmarks/bench_train.py --plant poly --models aae,iql \\
        --dataset /tmp/new_store/polymerization-cstr/dataset/v0001/data.parquet \\
        --reference /tmp/new_store
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _timed(train: Any) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    load_before = os.getloadavg()[0]
    started = time.perf_counter()
    model, metrics = train()
    timing = {
        "seconds": time.perf_counter() - started,
        "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
    }
    return model, metrics, timing


def _files(model: Any, directory: Path) -> dict[str, bytes]:
    """The saved files of ``model`` whose bytes identify it (not model.json, not model.pt)."""
    model.save(directory)
    skip = {"model.json", "model.pt"}  # timings / torch's random serialization id
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir()) if p.name not in skip}


def _same_aae(a: Any, b: Any) -> bool:
    import torch

    first, second = a.networks_.state_dict(), b.networks_.state_dict()
    return list(first) == list(second) and all(torch.equal(first[k], second[k]) for k in first)


def _headline(kind: str, metrics: dict[str, Any]) -> dict[str, Any]:
    if kind == "critic":
        return {"r2_holdout_runs": metrics["r2_holdout_runs"]}
    if kind == "aae":
        return {"test_mse": metrics["test_mse"], "test_mse_raw": metrics["test_mse_raw"]}
    return {
        "policy_r2_holdout": metrics["policy_r2_holdout"],
        "q_r2_holdout": metrics["q_r2_holdout"],
    }


def _override(config: Any, settings: str) -> Any:
    """``config`` with ``KEY=VALUE[,KEY=VALUE]`` applied (``q.max_bin=128`` reaches a sub-table)."""
    for item in settings.split(","):
        key, value = item.split("=", 1)
        try:
            parsed: Any = json.loads(value)
        except ValueError:
            parsed = value  # a bare word: a string setting
        if "." in key:
            table, field = key.split(".", 1)
            config = replace(config, **{table: replace(getattr(config, table), **{field: parsed})})
        else:
            config = replace(config, **{key: parsed})
    return config


def _paths(kind: str, config: Any, args: argparse.Namespace) -> dict[str, tuple[Any, dict]]:
    """(config, trainer keywords) of the current and the new path of ``kind``."""
    if kind == "critic":
        return {
            "current": (replace(config, n_jobs=1), {}),
            "new": (replace(config, n_jobs=2), {}),
        }
    if kind == "aae":
        return {"current": (config, {"loop": "modules"}), "new": (config, {"loop": "lean"})}
    iql = replace(config, n_jobs=args.iql_jobs)
    return {
        "current": (iql, {"training_predictions": "trees"}),
        "new": (iql, {"training_predictions": "cache"}),
    }


def _reference(kind: str, model: Any, store: Path, spec: Any, work: Path) -> bool | None:
    """Whether ``model`` equals the v1 ``kind`` artifact of ``store`` (None: no such artifact)."""
    saved = store / spec.id / kind / "v0001"
    if not saved.is_dir():
        return None
    if kind == "aae":
        from hoflon_cli.learn.aae import AdversarialAutoencoder

        return _same_aae(model, AdversarialAutoencoder.load(saved, scoring="torch"))
    files = _files(model, work / f"ref-{kind}")
    return all((saved / name).read_bytes() == data for name, data in files.items())


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="poly", help="poly or paper")
    parser.add_argument("--n-runs", type=int, default=100, help="runs in the generated dataset")
    parser.add_argument("--dataset", type=Path, help="a dataset file instead of generating one")
    parser.add_argument("--seed", type=int, default=0, help="dataset and model seed")
    parser.add_argument("--profile", default=None, help="config profile, e.g. small")
    parser.add_argument("--models", default="critic,aae,iql", help="comma-separated subset")
    parser.add_argument("--jobs", type=int, default=1, help="dataset generation workers")
    parser.add_argument("--iql-jobs", type=int, default=1, help="XGBoost threads of both IQL runs")
    parser.add_argument("--reference", type=Path, help="a store whose v1 models to compare with")
    parser.add_argument(
        "--candidate", action="append", default=[], help="MODEL:KEY=VALUE[,...], repeatable"
    )
    args = parser.parse_args(argv)

    import torch  # noqa: F401 - imported before any timing, which would otherwise pay for it
    import xgboost  # noqa: F401

    from hoflon_cli.config import load_config
    from hoflon_cli.data.generate import generate_dataset
    from hoflon_cli.learn.aae import AAEConfig, train_aae
    from hoflon_cli.learn.critic import CriticConfig, train_critic
    from hoflon_cli.learn.iql import IQLConfig, train_iql
    from hoflon_cli.plants.registry import get_plant

    plant = get_plant(args.plant)
    spec = plant.spec
    started = time.perf_counter()
    if args.dataset is not None:
        import pandas as pd

        frame = pd.read_parquet(args.dataset)
    else:
        frame = generate_dataset(plant, args.n_runs, args.seed, jobs=args.jobs).frame
    result: dict[str, Any] = {
        "plant": spec.id,
        "dataset": str(args.dataset) if args.dataset else f"generated, {args.n_runs} runs",
        "n_rows": len(frame),
        "profile": args.profile,
        "seed": args.seed,
        "cpus": os.cpu_count(),
        "dataset_seconds": time.perf_counter() - started,
    }
    jobs = {
        "critic": (CriticConfig, train_critic),
        "aae": (AAEConfig, train_aae),
        "iql": (IQLConfig, train_iql),
    }
    candidates: dict[str, list[str]] = {}
    for item in args.candidate:
        kind, _, settings = item.partition(":")
        candidates.setdefault(kind, []).append(settings)
    work = Path(tempfile.mkdtemp(prefix="bench_train_"))
    for kind in args.models.split(","):
        if kind not in jobs:
            sys.exit(f"unknown model '{kind}' (known: {', '.join(jobs)})")
        cls, train = jobs[kind]
        config = load_config(cls, plant, kind, profile=args.profile)
        entry: dict[str, Any] = {}
        models = {}
        for path, (path_config, keywords) in _paths(kind, config, args).items():
            model, metrics, timing = _timed(
                lambda t=train, c=path_config, k=keywords: t(frame, spec, c, args.seed, **k)
            )
            models[path] = model
            entry[path] = {**keywords, **timing, **_headline(kind, metrics)}
            if kind == "critic":
                entry[path]["n_jobs"] = path_config.n_jobs
            print(f"{kind} {path}: {entry[path]}", file=sys.stderr, flush=True)
        entry["speedup"] = entry["current"]["seconds"] / entry["new"]["seconds"]
        current_files = _files(models["current"], work / f"{kind}-current")
        new_files = _files(models["new"], work / f"{kind}-new")
        entry["identical_files"] = current_files == new_files
        if kind == "aae":
            entry["identical_weights"] = _same_aae(models["current"], models["new"])
        if args.reference is not None:
            entry["identical_to_reference"] = _reference(
                kind, models["new"], args.reference, spec, work
            )
        for settings in candidates.get(kind, []):
            changed = _override(config, settings)
            model, metrics, timing = _timed(lambda t=train, c=changed: t(frame, spec, c, args.seed))
            same = _files(model, work / f"{kind}-candidate-{len(entry.get('candidates', []))}")
            entry.setdefault("candidates", []).append(
                {
                    "settings": settings,
                    **timing,
                    **_headline(kind, metrics),
                    "speedup_over_current": entry["current"]["seconds"] / timing["seconds"],
                    "identical_files_to_current": same == current_files,
                }
            )
            print(f"{kind} {settings}: {entry['candidates'][-1]}", file=sys.stderr, flush=True)
        result[kind] = entry
    sys.stdout.write(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
